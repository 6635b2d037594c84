"""`hiermap up`: router + every service as separate OS processes, one replay, a summary, a clean stop.

`ProcessGroup` starts children (`python -m services.cli ...`, logs to files), watches that none dies
early (its log tail becomes the error message) and stops them: SIGINT, then SIGKILL after a
deadline. `Observer` is the launcher's own Zenoh client: liveliness, diag and belief streams.
Every wait is a condition with a deadline (a port accepting connections, liveliness tokens, the
ingest's `done` counter, the recorder holding the last belief), never a fixed sleep.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from hiermap.errors import HiermapError, InputError
from schemas import batch, codec
from schemas import messages as m
from schemas.recording_peek import peek
from services.catalog import PIPELINE
from services.session import open_session, zenoh_config

log = logging.getLogger(__name__)


class LaunchError(HiermapError):
    """A child process failed to start, died, or a condition was not met before its deadline."""


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _host_port(endpoint: str) -> tuple[str, int]:
    hostport = endpoint.split("/", 1)[1].split("#")[0]
    host, port = hostport.rsplit(":", 1)
    return host, int(port)


def wait_port(endpoint: str, deadline_s: float, alive: Callable[[], None] = lambda: None) -> None:
    host, port = _host_port(endpoint)
    t_end = time.monotonic() + deadline_s
    while time.monotonic() < t_end:
        alive()
        with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.2):
            return
        time.sleep(0.05)  # polling interval of a condition with a deadline
    raise LaunchError(f"router did not listen on {endpoint} within {deadline_s} s")


SINGLE_THREAD_BLAS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
CHECK_PERIOD_S = 0.2  # `Observer.wait_for`: how often it looks for a dead child while it waits
# a belief wakes the waiters at most this often (at --rate max ~1,000 a second would each wake the
# launcher's main thread); waiters re-test their predicate every WAIT_POLL_S in any case
NOTIFY_PERIOD_S = 0.01
WAIT_POLL_S = 0.05


def child_env() -> dict[str, str]:
    """The children's environment: one BLAS thread per process unless the user chose otherwise.
    Seven processes on a few cores with multi-threaded BLAS spin against each other (an eigh of
    180x180 went from 2 ms to 0.5 s under that contention)."""
    env = dict(os.environ)
    for name in SINGLE_THREAD_BLAS:
        env.setdefault(name, "1")
    return env


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path

    def tail(self, n: int = 12) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


@dataclass
class ProcessGroup:
    log_dir: Path
    children: list[Child] = field(default_factory=list)

    def start(self, name: str, args: list[str], env: dict[str, str] | None = None) -> Child:
        log_path = self.log_dir / f"{name.replace('/', '_')}.log"
        f = open(log_path, "wb")  # noqa: SIM115 - owned by the child
        cmd = [sys.executable, "-m", "services.cli", *args]
        proc = subprocess.Popen(
            cmd,
            stdout=f,
            stderr=subprocess.STDOUT,
            env={**child_env(), "HIERMAP_PARENT_PID": str(os.getpid()), **(env or {})},
            start_new_session=True,  # Ctrl-C reaches only the launcher, which stops the children in order
        )
        f.close()
        child = Child(name, proc, log_path)
        self.children.append(child)
        log.info("started %s (pid %d): %s", name, proc.pid, " ".join(cmd))
        return child

    def start_router(self, endpoint: str, deadline_s: float, args: list[str] | None = None) -> Child:
        """`hiermap router --listen endpoint [args]`, returned once it listens (or LaunchError)."""
        child = self.start("router", ["router", "--listen", endpoint, *(args or [])])
        wait_port(endpoint, deadline_s, self.check)
        return child

    def check(self) -> None:
        for c in self.children:
            code = c.proc.poll()
            if code is not None:
                raise LaunchError(
                    f"{c.name} (pid {c.proc.pid}) exited with code {code}; log {c.log_path}:\n{c.tail()}"
                )

    def _force(self, child: Child, deadline_s: float) -> None:
        """A child that ignored SIGINT: dump its threads' stacks into its log (SIGUSR1, faulthandler),
        log the tail, SIGKILL it."""
        with contextlib.suppress(ProcessLookupError):
            child.proc.send_signal(signal.SIGUSR1)
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.proc.wait(0.5)
        log.warning(
            "%s did not stop within %s s: SIGKILL; log tail:\n%s", child.name, deadline_s, child.tail(40)
        )
        child.proc.kill()
        child.proc.wait(5)

    def stop(self, child: Child, deadline_s: float = 10.0) -> int | None:
        if child.proc.poll() is None:
            child.proc.send_signal(signal.SIGINT)
            try:
                child.proc.wait(deadline_s)
            except subprocess.TimeoutExpired:
                self._force(child, deadline_s)
        return child.proc.returncode

    def stop_all(self, deadline_s: float = 10.0, children: list[Child] | None = None) -> None:
        """SIGINT (once) to every child at once, newest first, then SIGKILL whatever outlives the deadline."""
        chosen = list(self.children if children is None else children)
        for c in reversed(chosen):
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGINT)
        t_end = time.monotonic() + deadline_s
        for c in reversed(chosen):
            try:
                c.proc.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._force(c, deadline_s)


class Observer:
    """The launcher's Zenoh client: newest belief / verification seq per vehicle (with the monotonic
    times the first and the newest arrived, for the bench), latest diag per service."""

    def __init__(self, session: zenoh.Session, prefix: str):
        self.session = session
        self.prefix = prefix
        self.cond = threading.Condition()
        self.belief_seq: dict[str, int] = {}
        self.verify_seq: dict[str, int] = {}
        self.seen: dict[tuple[str, str], tuple[float, float]] = {}  # (vehicle, stream) -> first, newest
        self.max_verify_lag: dict[str, int] = {}  # newest belief seq - newest verification seq, max
        self.diag: dict[str, Any] = {}
        self._notified = 0.0  # when a belief / verification last woke the waiters
        self._subs = [
            session.declare_subscriber(f"{prefix}/*/belief", self._on_belief),
            session.declare_subscriber(f"{prefix}/*/verify", self._on_verification),
            session.declare_subscriber(f"{prefix}/*/diag", self._on_diag),
        ]

    def _newer(self, newest: dict[str, int], stream: str, vehicle: str, seq: int) -> None:
        if seq > newest.get(vehicle, -1):
            now = time.monotonic()
            newest[vehicle] = seq
            self.seen[(vehicle, stream)] = (self.seen.get((vehicle, stream), (now, now))[0], now)
            lag = self.belief_seq.get(vehicle, -1) - self.verify_seq.get(vehicle, -1)
            self.max_verify_lag[vehicle] = max(self.max_verify_lag.get(vehicle, 0), lag)
            if now - self._notified >= NOTIFY_PERIOD_S:  # waiters poll every WAIT_POLL_S anyway
                self._notified = now
                self.cond.notify_all()

    @staticmethod
    def _newest(sample: zenoh.Sample, cls: type) -> dict[str, Any] | None:
        """The header of the newest message a sample carries (a batch's last item): seq and vehicle,
        framing checked (`peek`). This monitor tracks progress only; the stages validate every value
        they consume. None for anything that does not parse."""
        payload = sample.payload.to_bytes()
        try:
            if batch.is_batch(str(sample.encoding)):
                payload = batch.unpack(payload)[-1][1]
            return peek(payload, cls)
        except InputError:
            return None

    def _on_belief(self, sample: zenoh.Sample) -> None:
        f = self._newest(sample, m.Belief)
        if f is not None:
            with self.cond:
                self._newer(self.belief_seq, "belief", f["vehicle"], f["seq"])

    def _on_verification(self, sample: zenoh.Sample) -> None:
        f = self._newest(sample, m.Verification)
        if f is not None:
            with self.cond:
                self._newer(self.verify_seq, "verify", f["vehicle"], f["seq"])

    def _on_diag(self, sample: zenoh.Sample) -> None:
        try:
            d = codec.decode(sample.payload.to_bytes(), m.Diagnostics)
        except InputError:
            return
        with self.cond:
            self.diag[f"{d.vehicle}/{d.service}"] = d
            self.cond.notify_all()

    def alive(self) -> set[str]:
        names = set()
        for reply in self.session.liveliness().get(f"{self.prefix}/*/alive/*", timeout=2.0):
            if reply.ok is not None:
                parts = str(reply.ok.key_expr).split("/")
                names.add(f"{parts[-3]}/{parts[-1]}")
        return names

    def wait_alive(self, wanted: set[str], deadline_s: float, check: Callable[[], None]) -> None:
        t_end = time.monotonic() + deadline_s
        missing = set(wanted)
        while time.monotonic() < t_end:
            check()
            missing = wanted - self.alive()
            if not missing:
                return
            with self.cond:
                self.cond.wait(0.1)
        raise LaunchError(f"services not alive within {deadline_s} s: {sorted(missing)}")

    def wait_for(
        self, predicate: Callable[[], bool], deadline_s: float, what: str, check: Callable[[], None]
    ) -> None:
        t_end = time.monotonic() + deadline_s
        checked = 0.0
        with self.cond:
            while not predicate():
                now = time.monotonic()
                remaining = t_end - now
                if remaining <= 0:
                    raise LaunchError(f"timed out after {deadline_s} s waiting for {what}")
                if now - checked >= CHECK_PERIOD_S:  # not at every belief: it polls every child process
                    checked = now
                    self.cond.release()
                    try:
                        check()
                    finally:
                        self.cond.acquire()
                self.cond.wait(min(WAIT_POLL_S, remaining))

    def counter(self, name: str, key: str, default: int = -1) -> int:
        d = self.diag.get(name)
        return default if d is None else int(d.counters.get(key, default))

    def latest(self, key: str) -> Any:
        for reply in self.session.get(key, timeout=5.0):
            if reply.ok is not None:
                return codec.decode_any(reply.ok.payload.to_bytes(), str(reply.ok.encoding))
        return None

    def history_last(self, vehicle: str, suffix: str) -> Any:
        for reply in self.session.get(
            f"{self.prefix}/{vehicle}/query/history?key={suffix};last=1", timeout=5.0
        ):
            if reply.ok is not None:
                return codec.decode_any(reply.ok.payload.to_bytes(), str(reply.ok.encoding))
        return None


@dataclass
class System:
    """A running deployment: endpoint, children, observer (see `start_system`)."""

    endpoint: str
    group: ProcessGroup
    observer: Observer
    session: zenoh.Session
    prefix: str
    vehicles: list[str]
    children: dict[str, Child] = field(default_factory=dict)
    args: dict[str, list[str]] = field(default_factory=dict)

    def service_args(self, name: str, vehicle: str, extra: list[str] | None = None) -> list[str]:
        return [
            "service",
            name,
            "--vehicle",
            vehicle,
            "--prefix",
            self.prefix,
            "--connect",
            self.endpoint,
            *(extra or []),
        ]

    def start_service(self, name: str, vehicle: str, extra: list[str] | None = None) -> Child:
        child = self.group.start(f"{vehicle}/{name}", self.service_args(name, vehicle, extra))
        self.children[f"{vehicle}/{name}"] = child
        self.args[f"{vehicle}/{name}"] = list(extra or [])
        return child

    def start_uav(self, recording: str, uav: str = "uav1") -> Child:
        """The UAV image provider, publishing the GeoImage of `recording` (cached for late joiners)."""
        return self.group.start("uav", self.service_args("uav", uav, ["--recording", str(recording)]))

    def kill(self, name: str, deadline_s: float = 10.0) -> None:
        """SIGKILL one service ("ugv1/bayes") and wait until its liveliness token is gone."""
        child = self.children.pop(name)
        self.group.children.remove(child)
        child.proc.kill()
        child.proc.wait(deadline_s)
        t_end = time.monotonic() + deadline_s
        while name in self.observer.alive():
            if time.monotonic() > t_end:
                raise LaunchError(
                    f"{name} killed but its liveliness token is still there after {deadline_s} s"
                )
            with self.observer.cond:
                self.observer.cond.wait(0.05)

    def wait_recorded(self, counts: dict[str, int], vehicle: str = "ugv1", deadline_s: float = 120.0) -> None:
        """Until the vehicle's ingest is done and its recorder holds at least `counts[stream]` messages
        per stream ("label", "eigen/frame", ...)."""
        obs = self.observer

        def complete() -> bool:
            if obs.counter(f"{vehicle}/ingest", "done", 0) != 1:
                return False
            return all(obs.counter(f"{vehicle}/recorder", f"n_{s.replace('/', '_')}", 0) >= n
                       for s, n in counts.items())

        obs.wait_for(complete, deadline_s, "ingest done and every output recorded", self.group.check)

    def restart(self, name: str, deadline_s: float = 60.0) -> Child:
        """Start a killed service again with the same arguments and wait for its liveliness."""
        vehicle, service = name.split("/", 1)
        child = self.start_service(service, vehicle, self.args[name])
        self.observer.wait_alive({name}, deadline_s, self.group.check)
        return child


@contextlib.contextmanager
def start_system(
    vehicles: list[str],
    prefix: str = "hiermap",
    listen: str = "auto",
    log_dir: str | Path | None = None,
    services: tuple[str, ...] = PIPELINE,
    extra: Callable[[str, str], list[str]] | None = None,
    deadline_s: float = 120.0,
):
    """Router + `services` per vehicle, all alive; yields a `System`; stops everything on exit."""
    tmp = None
    if log_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="hiermap-up-")
        log_dir = tmp.name
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    endpoint = free_endpoint() if listen == "auto" else listen
    group = ProcessGroup(log_dir)
    try:
        group.start_router(endpoint, deadline_s)
        with open_session(zenoh_config(connect=endpoint)) as session:
            system = System(endpoint, group, Observer(session, prefix), session, prefix, vehicles)
            for v in vehicles:
                for name in services:
                    system.start_service(name, v, extra(name, v) if extra else None)
            system.observer.wait_alive(
                {f"{v}/{s}" for v in vehicles for s in services}, deadline_s, group.check
            )
            yield system
            # stop the services while the launcher's session is still open, the router last
            group.stop_all(children=group.children[1:])
    finally:
        group.stop_all()
        if tmp is not None:
            tmp.cleanup()
