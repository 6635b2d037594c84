"""Read `deploy/docker-compose.yml` and turn it into the same topology as local OS processes.

No Docker engine runs on the development machines, so the compose file is checked by running what
it describes as plain processes against a Python Zenoh router on loopback (`hiermap compose-run`):
`load_compose` parses it, `plan_local` maps each service to a process (`services/compose_run.py`
supervises them). The mapping rules, also in docs/deploy.md:

1. The service whose image is `eclipse/zenoh:*` is the router. Its `-c FILE` becomes
   `hiermap router --config FILE'` where FILE' is FILE with the rules below applied.
2. A service built from the repo (`build:`) or using a `hiermap*` image runs
   `python -m services.cli <command...>` (the image's entrypoint is `hiermap`).
3. `tcp/<compose service>:<port>` (and `tls/...`, any protocol) and `tcp/0.0.0.0:<port>` become
   `<proto>/127.0.0.1:<free port>`, one free port per (service, port), so runs never collide.
4. A path inside a bind mount (`./zenoh:/etc/zenoh`) becomes the host path; a named volume
   (`journals:/data`) becomes a fresh directory `<run dir>/volumes/<name>`.
5. Every Zenoh config file named in an argument or an environment value (`*.json5`,
   `ZENOH_CONFIG`) is loaded with `zenoh.Config.from_file`, rewritten by rules 3-4 (endpoints,
   the users file, TLS certificate paths) and written into the run directory.
6. `${VAR}` and `${VAR:-default}` in the compose file are interpolated from the environment, as
   docker compose does.
"""

from __future__ import annotations

import json
import os
import re
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hiermap.errors import ConfigError
from services.session import zenoh_reason

ROUTER_IMAGE = "eclipse/zenoh"
_ENDPOINT_RE = re.compile(
    r"^(?P<proto>[a-z0-9-]+)/(?P<host>\[[^\]]*\]|[^:/\[\]]+):(?P<port>\d+)(?P<rest>.*)$"
)
_INTERP_RE = re.compile(r"\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?::-(?P<default>[^}]*))?\}")
_ANY_HOSTS = {"0.0.0.0", "[::]", "localhost", "127.0.0.1"}


@dataclass(frozen=True)
class Mount:
    """One volume entry: `source` is a host path (bind mount) or a volume name."""

    source: str
    target: str
    named: bool
    read_only: bool


@dataclass(frozen=True)
class ComposeService:
    name: str
    image: str | None
    built: bool
    command: list[str]
    environment: dict[str, str]
    mounts: list[Mount]
    depends_on: dict[str, str]  # service -> condition
    healthcheck: list[str] | None
    restart: str
    profiles: list[str] = field(default_factory=list)
    build_context: Path | None = None
    stop_grace_s: float = 10.0  # compose's stop_grace_period (default 10 s)

    @property
    def is_router(self) -> bool:
        return (self.image or "").split(":")[0] == ROUTER_IMAGE


@dataclass(frozen=True)
class ComposeProject:
    path: Path
    services: dict[str, ComposeService]
    volumes: list[str]
    extensions: dict[str, Any] = field(default_factory=dict)

    @property
    def directory(self) -> Path:
        return self.path.parent


def _interpolate(value: Any, env: dict[str, str]) -> Any:
    if isinstance(value, str):
        return _INTERP_RE.sub(lambda m: env.get(m["name"]) or (m["default"] or ""), value)
    if isinstance(value, list):
        return [_interpolate(v, env) for v in value]
    if isinstance(value, dict):
        return {k: _interpolate(v, env) for k, v in value.items()}
    return value


def _as_argv(value: Any, where: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        import shlex

        return shlex.split(value)
    if isinstance(value, list) and all(isinstance(v, (str, int, float)) for v in value):
        return [str(v) for v in value]
    raise ConfigError(f"{where}: expected a string or a list of strings, got {value!r}")


def _environment(value: Any, where: str) -> dict[str, str]:
    if value is None:
        return {}
    if isinstance(value, dict):
        return {str(k): "" if v is None else str(v) for k, v in value.items()}
    if isinstance(value, list):
        out = {}
        for item in value:
            key, sep, val = str(item).partition("=")
            if not sep:
                raise ConfigError(f"{where}: entry {item!r} has no '=': write KEY=value")
            out[key] = val
        return out
    raise ConfigError(f"{where}: expected a mapping or a list of KEY=value, got {value!r}")


def _mounts(value: Any, where: str, named_volumes: list[str]) -> list[Mount]:
    mounts = []
    for item in value or []:
        if isinstance(item, dict):
            source, target = str(item.get("source", "")), str(item.get("target", ""))
            read_only = bool(item.get("read_only", False))
        else:
            parts = str(item).split(":")
            if len(parts) not in (2, 3):
                raise ConfigError(f"{where}: volume {item!r} is not SOURCE:TARGET[:ro]")
            source, target = parts[0], parts[1]
            read_only = len(parts) == 3 and "ro" in parts[2].split(",")
        named = not source.startswith((".", "/", "~"))
        if named and source not in named_volumes:
            raise ConfigError(f"{where}: volume {source!r} is not declared under top-level 'volumes:'")
        if not target.startswith("/"):
            raise ConfigError(f"{where}: volume target {target!r} must be an absolute container path")
        mounts.append(Mount(source, target, named, read_only))
    return mounts


def _depends_on(value: Any, where: str) -> dict[str, str]:
    if value is None:
        return {}
    if isinstance(value, list):
        return {str(v): "service_started" for v in value}
    if isinstance(value, dict):
        return {str(k): str((v or {}).get("condition", "service_started")) for k, v in value.items()}
    raise ConfigError(f"{where}: expected a list or a mapping, got {value!r}")


_DURATION_RE = re.compile(r"(\d+(?:\.\d+)?)(us|ms|s|m|h)")
_UNIT_S = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0}


def _duration_s(value: Any, where: str) -> float:
    """A compose duration (`30s`, `1m30s`, `500ms`) in seconds."""
    text = str(value)
    parts = _DURATION_RE.findall(text)
    if not parts or "".join(n + u for n, u in parts) != text:
        raise ConfigError(f"{where}: {text!r} is not a duration like 10s, 1m30s or 500ms")
    return sum(float(n) * _UNIT_S[u] for n, u in parts)


def _build_context(build: Any, directory: Path) -> Path | None:
    if build is None:
        return None
    context = build.get("context", ".") if isinstance(build, dict) else str(build)
    return (directory / context).resolve()


def _read_yaml(path: Path) -> dict[str, Any]:
    import yaml

    if not path.is_file():
        raise ConfigError(f"compose file {str(path)!r} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"compose file {str(path)!r} is not valid YAML: {exc}") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("services"), dict) or not raw["services"]:
        raise ConfigError(f"compose file {str(path)!r}: needs a non-empty top-level 'services:' mapping")
    return raw


def _merge(base: Any, over: Any, key: str = "") -> Any:
    """Compose's merge of an override file: mappings merge recursively, `environment` by variable,
    `volumes` by container target; `command`, `entrypoint`, `healthcheck.test` and other scalars
    and lists are replaced."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base[k], v, k) if k in base else v
        return out
    if key == "environment":
        return {**_environment(base, key), **_environment(over, key)}
    if key == "volumes" and isinstance(base, list) and isinstance(over, list):
        target = lambda v: v.get("target") if isinstance(v, dict) else str(v).split(":")[1]  # noqa: E731
        replaced = {target(v) for v in over}
        return [v for v in base if target(v) not in replaced] + list(over)
    return over


def load_compose(path: str | Path | list[str | Path], env: dict[str, str] | None = None) -> ComposeProject:
    """Parse and validate a compose file, or a base file plus override files (`-f a.yml -f b.yml`),
    in the subset of the compose spec this project uses. Relative paths are relative to the first."""
    paths = [Path(p).resolve() for p in (path if isinstance(path, list) else [path])]
    raw = _read_yaml(paths[0])
    for extra in paths[1:]:
        raw = _merge(raw, _read_yaml(extra))
    path = paths[0]
    raw = _interpolate(raw, dict(os.environ) if env is None else env)
    named_volumes = list((raw.get("volumes") or {}).keys())
    services = {}
    for name, spec in raw["services"].items():
        where = f"{path.name}: services.{name}"
        if not isinstance(spec, dict):
            raise ConfigError(f"{where}: expected a mapping, got {spec!r}")
        if "image" not in spec and "build" not in spec:
            raise ConfigError(f"{where}: needs 'image:' or 'build:'")
        health = spec.get("healthcheck")
        test = _as_argv(health.get("test"), f"{where}.healthcheck.test") if isinstance(health, dict) else None
        if test and test[0] in ("CMD", "CMD-SHELL"):
            test = test[1:] if test[0] == "CMD" else ["sh", "-c", " ".join(test[1:])]
        services[name] = ComposeService(
            name=name,
            image=spec.get("image"),
            built="build" in spec,
            command=_as_argv(spec.get("command"), f"{where}.command"),
            environment=_environment(spec.get("environment"), f"{where}.environment"),
            mounts=_mounts(spec.get("volumes"), f"{where}.volumes", named_volumes),
            depends_on=_depends_on(spec.get("depends_on"), f"{where}.depends_on"),
            healthcheck=test or None,
            restart=str(spec.get("restart", "no")),
            profiles=[str(p) for p in spec.get("profiles") or []],
            build_context=_build_context(spec.get("build"), path.parent),
            stop_grace_s=_duration_s(spec.get("stop_grace_period", "10s"), f"{where}.stop_grace_period"),
        )
    for svc in services.values():
        for dep in svc.depends_on:
            if dep not in services:
                raise ConfigError(
                    f"{path.name}: services.{svc.name}.depends_on names unknown service {dep!r}"
                )
    extensions = {k: v for k, v in raw.items() if k.startswith("x-")}
    return ComposeProject(path, services, named_volumes, extensions)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalMapper:
    """Rules 3-5: container endpoints, paths and Zenoh config files -> their local equivalents."""

    def __init__(self, project: ComposeProject, run_dir: Path) -> None:
        self.project = project
        self.run_dir = run_dir
        self.ports: dict[tuple[str, int], int] = {}
        self._written: dict[Path, Path] = {}

    def local_port(self, service: str, port: int) -> int:
        if (service, port) not in self.ports:
            self.ports[(service, port)] = free_port()
        return self.ports[(service, port)]

    def endpoint(self, endpoint: str, owner: str) -> str:
        """`tcp/router:7447` -> `tcp/127.0.0.1:<port>`; `tcp/0.0.0.0:7447` (owner listens) likewise."""
        m = _ENDPOINT_RE.match(endpoint)
        if not m:
            return endpoint
        host = m["host"]
        if host in self.project.services:
            service = host
        elif host in _ANY_HOSTS:
            service = owner
        else:
            return endpoint  # a real external address: leave it alone
        port = self.local_port(service, int(m["port"]))
        return f"{m['proto']}/127.0.0.1:{port}{m['rest']}"

    def path(self, value: str, service: ComposeService) -> str:
        """A container path under one of the service's mounts -> the host path (longest mount wins)."""
        best = None
        for mount in service.mounts:
            t = mount.target.rstrip("/")
            if (value == t or value.startswith(t + "/")) and (best is None or len(t) > len(best.target)):
                best = mount
        if best is None:
            return value
        if best.named:
            base = self.run_dir / "volumes" / best.source
            base.mkdir(parents=True, exist_ok=True)
        else:
            base = (self.project.directory / os.path.expanduser(best.source)).resolve()
        rest = value[len(best.target.rstrip("/")) :].lstrip("/")
        return str(base / rest) if rest else str(base)

    def zenoh_config(self, container_path: str, service: ComposeService) -> str:
        """Rule 5: write the rewritten copy of a Zenoh config file and return its path."""
        import zenoh

        host = Path(self.path(container_path, service))
        if not host.is_file():
            raise ConfigError(
                f"services.{service.name}: Zenoh config {container_path!r} maps to {str(host)!r}, which "
                "does not exist; check the service's volumes"
            )
        try:
            data = json.loads(str(zenoh.Config.from_file(str(host))))
        except Exception as exc:  # zenoh raises its own ZError
            raise ConfigError(f"Zenoh config {str(host)!r} does not parse: {zenoh_reason(exc)}") from None

        def walk(node: Any, in_endpoints: bool = False) -> Any:
            if isinstance(node, dict):
                return {k: walk(v, in_endpoints or k == "endpoints") for k, v in node.items()}
            if isinstance(node, list):
                return [walk(v, in_endpoints) for v in node]
            if isinstance(node, str):
                return self.endpoint(node, service.name) if in_endpoints else self.path(node, service)
            return node

        data = walk(data)
        out = self.run_dir / "zenoh" / f"{service.name}-{host.stem}.json5"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(data, indent=1))
        zenoh.Config.from_file(str(out))  # the rewritten copy must still be a valid config
        return str(out)

    def value(self, value: str, service: ComposeService, env_key: str = "") -> str:
        if env_key == "ZENOH_CONFIG" or value.endswith(".json5"):
            return self.zenoh_config(value, service)
        return self.path(self.endpoint(value, service.name), service)


@dataclass
class LocalProcess:
    """One compose service as a local process."""

    name: str
    argv: list[str]
    env: dict[str, str]
    cwd: str
    restart: str
    depends_on: dict[str, str]
    healthcheck: list[str] | None
    stop_grace_s: float = 10.0


def _hiermap_argv(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def plan_local(
    project: ComposeProject, run_dir: Path, profiles: tuple[str, ...] = ()
) -> tuple[list[LocalProcess], LocalMapper]:
    """Rules 1-6 applied to every service (those of inactive `profiles` left out, as compose does);
    processes come out in dependency order. They run in the repo, i.e. the services' build context."""
    mapper = LocalMapper(project, run_dir)
    contexts = [s.build_context for s in project.services.values() if s.build_context is not None]
    cwd = str(contexts[0] if contexts else project.directory)
    plans = []
    for svc in _dependency_order(project):
        if svc.profiles and not set(svc.profiles) & set(profiles):
            continue
        if svc.is_router:
            args = svc.command
            if len(args) != 2 or args[0] not in ("-c", "--config"):
                raise ConfigError(
                    f"services.{svc.name}: the router's command must be ['-c', FILE], got {args!r}"
                )
            config = mapper.zenoh_config(args[1], svc)
            listen = json.loads(Path(config).read_text())["listen"]["endpoints"]
            listen = listen if isinstance(listen, list) else listen.get("router", [])
            if not listen:
                raise ConfigError(f"services.{svc.name}: router config {args[1]!r} has no listen/endpoints")
            argv = _hiermap_argv(["router", "--config", config, "--listen", listen[0]])
        elif svc.built or (svc.image or "").split("/")[-1].startswith("hiermap"):
            argv = _hiermap_argv([mapper.value(a, svc) for a in svc.command])
        else:
            raise ConfigError(
                f"services.{svc.name}: image {svc.image!r} is neither {ROUTER_IMAGE} nor the hiermap image; "
                "compose-run cannot run it as a local process"
            )
        env = dict(os.environ)
        env.update({k: mapper.value(v, svc, k) for k, v in svc.environment.items()})
        health = None
        if svc.healthcheck:
            cmd = svc.healthcheck
            mapped = [mapper.value(a, svc) for a in (cmd[1:] if cmd[0] == "hiermap" else cmd)]
            health = _hiermap_argv(mapped) if cmd[0] == "hiermap" else mapped
        plans.append(
            LocalProcess(svc.name, argv, env, cwd, svc.restart, svc.depends_on, health, svc.stop_grace_s)
        )
    return plans, mapper


def _dependency_order(project: ComposeProject) -> list[ComposeService]:
    order: list[ComposeService] = []
    state: dict[str, int] = {}

    def visit(name: str, chain: tuple[str, ...]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            raise ConfigError(f"{project.path.name}: depends_on cycle {' -> '.join((*chain, name))}")
        state[name] = 1
        for dep in project.services[name].depends_on:
            visit(dep, (*chain, name))
        state[name] = 2
        order.append(project.services[name])

    for name in project.services:
        visit(name, ())
    return order
