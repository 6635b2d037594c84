"""Supervise the local processes of a compose file and decide when its scenario is complete.

`Supervisor` starts the processes planned by `services.compose.plan_local` in dependency order
(honouring `depends_on` conditions and healthchecks), restarts failed ones by their restart policy,
and always stops every process group it started. `ScenarioWatcher` is the completion condition of a
replay scenario, observed on the wire: a belief for the last replayed frame of every vehicle.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hiermap.errors import ConfigError
from services.compose import LocalProcess


@dataclass
class RunResult:
    ok: bool
    message: str
    exit_codes: dict[str, int | None]
    restarts: dict[str, int]


class Supervisor:
    """Start the planned processes in dependency order, watch them, always stop them all.

    Restart policy as in compose, except that a process exiting 0 is never restarted (a finished
    replay is not replayed again). The run completes when `exit_code_from` exits (its code is the
    result, as `docker compose up --exit-code-from`) and, if given, `complete()` is true.
    """

    def __init__(
        self,
        plans: list[LocalProcess],
        log_dir: Path,
        *,
        timeout_s: float,
        exit_code_from: str | None,
        max_restarts: int = 3,
        poll_s: float = 0.1,
        on_started: Any = None,
    ) -> None:
        names = {p.name for p in plans}
        if exit_code_from is not None and exit_code_from not in names:
            raise ConfigError(
                f"exit-code-from {exit_code_from!r} is not a service; choose one of {sorted(names)}"
            )
        self.plans = {p.name: p for p in plans}
        self.log_dir = log_dir
        self.timeout_s = timeout_s
        self.exit_code_from = exit_code_from
        self.max_restarts = max_restarts
        self.poll_s = poll_s
        self.on_started = on_started  # called with a service name after its first start
        self.procs: dict[str, Any] = {}
        self.exit_codes: dict[str, int | None] = {}
        self.restarts: dict[str, int] = {p.name: 0 for p in plans}
        # healthchecks run in background probes, one at a time per service, all services at once;
        # a process found healthy stays healthy until it is restarted (compose's health state)
        self._healthy: dict[str, Any] = {}  # name -> the Popen found healthy
        self._probing: dict[str, threading.Thread] = {}
        self._probes: set[Any] = set()  # running healthcheck processes (killed at stop_all)
        self._probe_lock = threading.Lock()
        self._stopping = False

    def _start(self, name: str) -> None:
        plan = self.plans[name]
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - owned by the child's lifetime
        self.procs[name] = subprocess.Popen(
            plan.argv,
            env=plan.env,
            cwd=plan.cwd,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        log.close()
        self.exit_codes[name] = None

    def log_tail(self, name: str, lines: int = 12) -> str:
        path = self.log_dir / f"{name}.log"
        text = path.read_text(errors="replace").splitlines() if path.exists() else []
        return "\n".join(f"    {line}" for line in text[-lines:])

    def _condition_met(self, dep: str, condition: str) -> bool:
        proc = self.procs.get(dep)
        if proc is None:
            return False
        if condition == "service_completed_successfully":
            return proc.poll() == 0
        if condition == "service_healthy" and self.plans[dep].healthcheck:
            if self._healthy.get(dep) is proc:
                return True
            probe = self._probing.get(dep)
            if probe is None or not probe.is_alive():
                self._probing[dep] = threading.Thread(target=self._probe, args=(dep, proc), daemon=True)
                self._probing[dep].start()
            return False
        return True

    def _probe(self, name: str, proc: Any) -> None:
        """Run `name`'s healthcheck once (in a thread); remember `proc` as healthy on exit 0."""
        plan = self.plans[name]
        with self._probe_lock:
            if self._stopping:
                return
            check = subprocess.Popen(
                plan.healthcheck, env=plan.env, cwd=plan.cwd, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
            )
            self._probes.add(check)
        try:
            code = check.wait(timeout=30)
        except subprocess.TimeoutExpired:
            check.kill()
            code = check.wait()
        with self._probe_lock:
            self._probes.discard(check)
        if code == 0 and self.procs.get(name) is proc:
            self._healthy[name] = proc

    def _check(self, name: str) -> str | None:
        """Reap/restart one process; return a failure message when the run cannot continue."""
        proc = self.procs[name]
        code = proc.poll()
        if code is None or self.exit_codes.get(name) is not None:
            return None
        self.exit_codes[name] = code
        if code == 0:
            return None
        policy = self.plans[name].restart
        if policy in ("on-failure", "always", "unless-stopped") and self.restarts[name] < self.max_restarts:
            self.restarts[name] += 1
            self._start(name)
            return None
        if name == self.exit_code_from:
            return None  # its code is the run's result
        tail = self.log_tail(name)
        return f"service {name!r} exited with code {code} (restart: {policy}); last log lines:\n{tail}"

    def run(self, complete: Any = None) -> RunResult:
        deadline = time.monotonic() + self.timeout_s
        pending = list(self.plans)
        try:
            while time.monotonic() < deadline:
                for name in list(pending):
                    deps = self.plans[name].depends_on
                    if all(self._condition_met(d, c) for d, c in deps.items()):
                        self._start(name)
                        pending.remove(name)
                        if self.on_started is not None:
                            self.on_started(name)
                for name in list(self.procs):
                    failure = self._check(name)
                    if failure:
                        return self._result(False, failure)
                target = self.exit_codes.get(self.exit_code_from) if self.exit_code_from else None
                if target is not None:
                    if target != 0:
                        return self._result(
                            False,
                            f"service {self.exit_code_from!r} exited with code {target}; last log "
                            f"lines:\n{self.log_tail(self.exit_code_from)}",
                        )
                    if complete is None or complete():
                        return self._result(True, f"service {self.exit_code_from!r} completed (exit 0)")
                elif self.exit_code_from is None and not pending and complete is not None and complete():
                    return self._result(True, "completion condition met")
                time.sleep(self.poll_s)  # polling interval of the supervision loop, not a synchronization
            running = [n for n, p in self.procs.items() if p.poll() is None]
            waiting = f"; never started (dependencies not met): {pending}" if pending else ""
            return self._result(
                False,
                f"scenario did not complete within {self.timeout_s:g} s; still running: {running}"
                f"{waiting}; logs in {self.log_dir}",
            )
        finally:
            self.stop_all()

    def _result(self, ok: bool, message: str) -> RunResult:
        """Stop everything first, so the result holds every process's final exit code."""
        self.stop_all()
        return RunResult(ok, message, dict(self.exit_codes), dict(self.restarts))

    def stop_all(self) -> None:
        """SIGTERM every process group we started, SIGKILL those still running after the largest
        `stop_grace_period` of them (so a recorder can finish its file); kill running healthchecks."""
        with self._probe_lock:
            self._stopping = True
            for check in self._probes:
                with contextlib.suppress(ProcessLookupError):
                    check.kill()
        for thread in list(self._probing.values()):
            thread.join(5.0)
        procs = list(self.procs.items())[::-1]
        grace_s = max((self.plans[name].stop_grace_s for name, _ in procs), default=0.0)
        for _, proc in procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while any(p.poll() is None for _, p in procs) and time.monotonic() < deadline:
            time.sleep(0.05)  # polling the children's exit, bounded by the grace deadline
        for _, proc in procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for name, proc in procs:
            if self.exit_codes.get(name) is None:
                self.exit_codes[name] = proc.returncode


class ScenarioWatcher:
    """The completion condition of a replay scenario, observed on the wire as one participant.

    Subscribes to `<prefix>/*/diag` and `<prefix>/*/belief`. The ingest service reports in its diag
    `done=1` once its last frame was acknowledged, and `last_frame_seq`; the watcher checks that
    itself: `done(vehicles)` is true once, for every vehicle, ingest said done and a belief with
    seq >= that last frame seq was received by this observer.
    """

    def __init__(self, zenoh_config_path: str, prefix: str = "hiermap") -> None:
        self.config_path = zenoh_config_path
        self.prefix = prefix
        self.last_frame: dict[str, int] = {}  # vehicle -> last frame seq, once its ingest is done
        self.published: dict[str, int] = {}  # vehicle -> frames its ingest published
        self.beliefs: dict[str, int] = {}
        self.belief_seqs: dict[str, set[int]] = {}
        self.journaled: dict[str, tuple[int, int]] = {}  # vehicle -> recorder's (frames, beliefs)
        self.undecodable = 0
        self._session: Any = None
        self._lock = threading.Lock()

    def _on_sample(self, sample: Any) -> None:
        from services.inbox import sample_items

        try:
            items = sample_items(sample)  # a batch (schemas/batch.py): each of its messages
        except Exception:  # an envelope this observer cannot read does not count
            self.undecodable += 1
            return
        for payload, _encoding, _prev in items:
            self._on_message(str(sample.key_expr), payload)

    def _on_message(self, key: str, payload: bytes) -> None:
        from schemas.codec import decode_any

        try:
            msg = decode_any(payload)
        except Exception:  # a payload this observer cannot decode does not count
            self.undecodable += 1
            return
        vehicle = key.split("/")[-2]
        with self._lock:
            if key.endswith("/belief"):
                self.beliefs[vehicle] = max(int(msg.seq), self.beliefs.get(vehicle, -1))
                self.belief_seqs.setdefault(vehicle, set()).add(int(msg.seq))
            elif getattr(msg, "service", None) == "ingest" and msg.counters.get("done") == 1:
                self.last_frame[vehicle] = int(msg.counters["last_frame_seq"])
                self.published[vehicle] = int(msg.counters.get("published_frames", 0))
            elif getattr(msg, "service", None) == "recorder":
                self.journaled[vehicle] = (msg.counters.get("n_frame", 0), msg.counters.get("n_belief", 0))

    def open(self, deadline_s: float, gave_up: Any = None) -> None:
        """Open the session, retrying until the router accepts, `deadline_s` (monotonic) passes or
        `gave_up()` (e.g. "the router process exited") is true."""
        import zenoh

        conf = zenoh.Config.from_file(self.config_path)
        conf.insert_json5("connect/timeout_ms", "0")
        last: Exception | None = None
        while time.monotonic() < deadline_s and not (gave_up is not None and gave_up()):
            try:
                self._session = zenoh.open(conf)
                break
            except Exception as exc:  # the router is not listening yet
                last = exc
                time.sleep(0.2)  # retry interval while waiting for the router, not a synchronization
        if self._session is None:
            raise ConfigError(f"compose-run: could not reach the router as the observer: {last}")
        for suffix in ("diag", "belief"):
            self._session.declare_subscriber(f"{self.prefix}/*/{suffix}", self._on_sample)

    def done(self, vehicles: list[str], recorded: list[str] | tuple[str, ...] = ()) -> bool:
        """Every vehicle's replay is done and its last belief seen; for the vehicles in `recorded`
        (those with a recorder) the recorder's diag also says it journaled every published frame and
        every belief this observer saw, so stopping now loses nothing from the journals."""
        with self._lock:
            replayed = all(
                v in self.last_frame and self.beliefs.get(v, -1) >= self.last_frame[v] for v in vehicles
            )
            return replayed and all(
                v in self.journaled
                and self.journaled[v][0] >= self.published.get(v, 0)
                and self.journaled[v][1] >= len(self.belief_seqs.get(v, ()))
                for v in recorded
            )

    def summary(self) -> str:
        with self._lock:
            names = sorted(set(self.beliefs) | set(self.last_frame))
            return (
                ", ".join(
                    f"{v}: replay done up to seq {self.last_frame.get(v, '-')}, "
                    f"last belief seq {self.beliefs.get(v, '-')}"
                    for v in names
                )
                or "no beliefs seen"
            )

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None
