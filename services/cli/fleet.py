"""`hiermap compose-run`: run deploy/docker-compose.yml as local processes (no Docker engine needed)."""

from __future__ import annotations

from pathlib import Path

import typer

from hiermap.errors import HiermapError


class ComposeRunError(HiermapError):
    """The compose scenario did not complete (a service failed, or the deadline passed)."""


def _vehicle_of(argv: list[str], env: dict[str, str]) -> str | None:
    if "--vehicle" in argv and argv.index("--vehicle") + 1 < len(argv):
        return argv[argv.index("--vehicle") + 1]
    return env.get("HIERMAP_VEHICLE")


_HELP = (
    "Run the services of a docker-compose file as local processes against a Python Zenoh router "
    "(no Docker engine needed).\n\n"
    "Same commands and environment as in the containers, rewritten for loopback (rules in "
    "docs/deploy.md): tcp/router:7447 becomes tcp/127.0.0.1:<free port>, bind mounts become repo "
    "paths, named volumes fresh directories, Zenoh configs are rewritten copies.\n\n"
    "Services start in depends_on order (healthchecks honoured) and restart by their restart policy. "
    "Complete when every `service ingest` reported its replay done and, observed with the credentials "
    "of the x-hiermap.observer service, a belief for its last frame arrived, and every service named "
    "in x-hiermap.checks exited 0 (with --exit-code-from: when that service exits 0). "
    "Exit 0 when complete; otherwise exit 2 naming the failing service with its last log lines. "
    "Every process is stopped at the end.\n\n"
    "Examples:\n\n"
    "  hiermap compose-run deploy/docker-compose.yml --timeout 300\n\n"
    "  hiermap compose-run deploy/docker-compose.yml deploy/docker-compose.tls.yml   # TLS override"
)


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("compose-run", help=_HELP)
    def compose_run(
        compose_files: list[Path] = typer.Argument(
            None,
            help="Compose file, then override files merged onto it as with `docker compose -f A -f B` "
            "(default: deploy/docker-compose.yml).",
            show_default=False,
        ),
        timeout: float = typer.Option(600.0, "--timeout", min=1, help="Deadline of the whole scenario, s."),
        run_dir: Path | None = typer.Option(
            None,
            "--run-dir",
            help="Where logs, rewritten Zenoh configs and named volumes go (default: temp).",
        ),
        exit_code_from: str | None = typer.Option(
            None, "--exit-code-from", help="Complete when this service exits (its code is the result)."
        ),
        profile: list[str] = typer.Option([], "--profile", help="Also run services of this compose profile."),
        dry_run: bool = typer.Option(
            False, "--dry-run", help="Print the local command of every service; run none."
        ),
    ) -> None:
        import signal
        import tempfile

        from services.compose import load_compose, plan_local
        from services.compose_run import ScenarioWatcher, Supervisor

        files = list(compose_files or [Path("deploy/docker-compose.yml")])
        compose_file = files[0]
        project = load_compose(files)
        base = run_dir or Path(tempfile.mkdtemp(prefix="hiermap-compose-"))
        base.mkdir(parents=True, exist_ok=True)
        plans, mapper = plan_local(project, base, tuple(profile))
        if dry_run:
            for p in plans:
                changed = {
                    k: v for k, v in p.env.items() if project.services[p.name].environment.get(k) is not None
                }
                typer.echo(f"{p.name}: {' '.join(p.argv[1:])}  {changed or ''}")
            return
        ingests = {p.name: _vehicle_of(p.argv, p.env) for p in plans if p.argv[3:5] == ["service", "ingest"]}
        if exit_code_from is None and not ingests:
            raise ComposeRunError(
                f"{compose_file}: no `service ingest` to wait for; pass --exit-code-from SERVICE to choose "
                "the service whose exit completes the run"
            )
        watcher: ScenarioWatcher | None = None
        routers = [p.name for p in plans if project.services[p.name].is_router]
        checks = list((project.extensions.get("x-hiermap") or {}).get("checks") or [])
        unknown = [c for c in checks if c not in project.services]
        if unknown:
            raise ComposeRunError(f"{compose_file}: x-hiermap.checks names no service {unknown}")
        checks = [c for c in checks if c in {p.name for p in plans}]  # (a check of an inactive profile)
        if exit_code_from is None:
            observer = (project.extensions.get("x-hiermap") or {}).get("observer")
            if (
                observer not in project.services
                or "ZENOH_CONFIG" not in project.services[observer].environment
            ):
                raise ComposeRunError(
                    f"{compose_file}: x-hiermap.observer must name a service with ZENOH_CONFIG, "
                    f"got {observer!r}"
                )
            svc = project.services[observer]
            watcher = ScenarioWatcher(mapper.zenoh_config(svc.environment["ZENOH_CONFIG"], svc))

        def started(name: str) -> None:  # the observer subscribes before any replay can start
            import time

            if watcher is not None and name in routers:
                router = supervisor.procs[name]
                try:
                    watcher.open(time.monotonic() + 30, gave_up=lambda: router.poll() is not None)
                except HiermapError as exc:
                    raise ComposeRunError(f"{exc}; router log:\n{supervisor.log_tail(name)}") from None
            typer.echo(f"compose-run: started {name} (pid {supervisor.procs[name].pid})")

        vehicles = sorted(v for v in ingests.values() if v)
        recorded = sorted(
            v for p in plans if p.argv[3:5] == ["service", "recorder"] if (v := _vehicle_of(p.argv, p.env))
        )

        def complete() -> bool:  # ingest keeps serving its history after the replay: it never exits
            checked = all(supervisor.exit_codes.get(c) == 0 for c in checks)  # non-zero fails the run
            return watcher is not None and checked and watcher.done(vehicles, recorded)

        supervisor = Supervisor(
            plans, base / "logs", timeout_s=timeout, exit_code_from=exit_code_from, on_started=started
        )
        typer.echo(f"compose-run: {len(plans)} services, logs in {base / 'logs'}")

        def terminate(signum: int, frame: object) -> None:  # SIGTERM: stop the children like Ctrl-C
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, terminate)
        try:
            result = supervisor.run(complete if watcher is not None else None)
        except KeyboardInterrupt:  # every child was stopped by the supervisor on the way out
            raise ComposeRunError(
                "compose-run interrupted (SIGINT/SIGTERM); every service was stopped"
            ) from None
        finally:
            signal.signal(signal.SIGTERM, previous)
            summary = watcher.summary() if watcher is not None else ""
            if watcher is not None:
                watcher.close()
        for name, code in result.exit_codes.items():
            extra = f", restarted {result.restarts[name]}x" if result.restarts.get(name) else ""
            typer.echo(f"  {name:<22} exit {code}{extra}")
        if summary:
            typer.echo(f"  observed: {summary}")
        if not result.ok:
            raise ComposeRunError(f"compose-run failed: {result.message}")
        typer.echo(f"compose-run: complete ({result.message})")

    @app.command("healthcheck")
    def healthcheck(
        service: str = typer.Option(..., "--service", help="Service name (ingest, bayes, uav, ...)."),
        vehicle: str = typer.Option(..., "--vehicle", help="Vehicle (or UAV) the service runs for."),
        prefix: str = typer.Option("hiermap", "--prefix", help="Key prefix."),
        timeout: float = typer.Option(3.0, "--timeout", min=0.1, help="Seconds to wait for the token."),
        done: bool = typer.Option(
            False, "--done", help="Also require its diag counter done=1 (an ingest whose replay is done)."
        ),
    ) -> None:
        """Exit 0 if the service holds its liveliness token <prefix>/<vehicle>/alive/<service>, else 1.

        With --done also its diag (<prefix>/<vehicle>/diag) must say done=1: the ingest of a vehicle
        that must finish first (deploy/docker-compose.yml: UGV 1 maps, then UGV 2 drives).

        The container healthcheck of deploy/docker-compose.yml (and of `hiermap compose-run`). The
        Zenoh session comes from $ZENOH_CONFIG (or HIERMAP_CONNECT), i.e. the container's own
        credentials.

        Example:  ZENOH_CONFIG=deploy/zenoh/ugv1.json5 hiermap healthcheck --vehicle ugv1 --service bayes
        """
        import os

        from schemas.keys import Keys, check_name
        from services.session import open_session, zenoh_config

        key = (
            f"{Keys(prefix=prefix, vehicle=check_name(vehicle)).base}/alive/{check_name(service, 'service')}"
        )
        conf = zenoh_config(
            connect=None if os.environ.get("ZENOH_CONFIG") else os.environ.get("HIERMAP_CONNECT")
        )
        with open_session(conf) as session:
            alive = any(r.ok is not None for r in session.liveliness().get(key, timeout=timeout))
            finished = not done or (alive and _says_done(session, prefix, vehicle, service, timeout))
        typer.echo(f"{key}: {'alive' if alive else 'not alive'}{'' if finished else ', not done'}")
        if not (alive and finished):
            raise SystemExit(1)  # (typer.Exit codes are dropped by main's standalone_mode=False)


def _says_done(session: object, prefix: str, vehicle: str, service: str, timeout: float) -> bool:
    """True if `service` of `vehicle` answers its diag query with the counter done=1."""
    import zenoh

    from schemas import messages as m
    from schemas.keys import Keys
    from services import wire

    key = Keys(prefix=prefix, vehicle=vehicle).diag
    for reply in session.get(key, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):  # type: ignore[attr-defined]
        if reply.ok is None:
            continue
        try:
            diag = wire.decode(reply.ok.payload.to_bytes(), str(reply.ok.encoding), m.Diagnostics)
        except Exception:  # another participant's bad reply says nothing about this service
            continue
        if diag.service == service and diag.counters.get("done") == 1:
            return True
    return False
