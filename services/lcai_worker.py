"""LCAI off the hot path: triggers, coalescing and the worker thread of the `lcai` service (thesis §4).

A **trigger** names the state one optimization sees, so that its result does not depend on timing:

* `seq` S: the chain is built from exactly the frames/labels with seq ≤ S (never "whatever has
  arrived"). A confirmed loop event at seq S triggers at S once the service has consumed frame S;
  a new image triggers at the last seq consumed when the image arrived.
* the loops: every confirmed own-vehicle loop event with seq ≤ S (loop events arrive in seq order
  from the Bayes stage, so at a loop trigger all of them are there);
* `image_version`: which UAV image (a counter of distinct images received).

`Coalescer`: at most one optimization runs; triggers that arrive meanwhile merge into ONE pending
trigger (max seq, newest image), run once more afterwards. The seq a run uses never goes below the
last run's (the published optimum never moves back in time).

`run_job` is a pure function of a `Job` (seeded GA: same job → same bytes): `build_configuration`
→ `with_loops` → `optimize`. Bad input (`HiermapError`, e.g. `LcaiError`: no coverage, blank image)
gives the unoptimized chain with `reason` set, never a NaN and never an exception.
`LcaiWorker` takes triggers on one daemon thread, builds each job there and runs it through
`ProcessRunner` (one spawned child process, so the optimizer shares no GIL with the service's
main loop; `run_job` in-thread is the alternative), and hands results back through a queue that the
service's main loop drains (all publishing stays on the main thread, in order).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hiermap.errors import HiermapError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Trigger:
    """What one optimization sees: frames/labels/loops with seq ≤ `seq`, image `image_version`."""

    seq: int
    image_version: int
    cause: str  # "loop", "image" or a "+"-joined merge of both

    def merge(self, other: Trigger) -> Trigger:
        causes = sorted(set(self.cause.split("+")) | set(other.cause.split("+")))
        return Trigger(
            max(self.seq, other.seq), max(self.image_version, other.image_version), "+".join(causes)
        )


class Coalescer:
    """One running job at most; triggers arriving while busy merge into one pending trigger."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending: Trigger | None = None
        self._busy = False
        self._floor_seq = -1
        self.submitted = 0
        self.coalesced = 0
        self.runs = 0

    def submit(self, trigger: Trigger) -> None:
        with self._cond:
            self.submitted += 1
            if self._pending is None:
                self._pending = trigger
            else:
                self.coalesced += 1
                self._pending = self._pending.merge(trigger)
            self._cond.notify_all()

    def take(self, timeout_s: float) -> Trigger | None:
        """The pending trigger once no job runs (None after `timeout_s`); marks the coalescer busy."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._pending is None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            t, self._pending, self._busy = self._pending, None, True
            self.runs += 1
            return replace(t, seq=max(t.seq, self._floor_seq))

    def done(self, trigger: Trigger) -> None:
        with self._cond:
            self._busy = False
            self._floor_seq = max(self._floor_seq, trigger.seq)
            self._cond.notify_all()

    @property
    def idle(self) -> bool:
        with self._cond:
            return self._pending is None and not self._busy


@dataclass
class Job:
    """Inputs of one optimization (see `Trigger`): frames and labels in seq order, loops (m, 2)
    submap ids, the image and the start pose (3,) world (first frame's gt pose, like GPS)."""

    trigger: Trigger
    frames: list[Any]
    labels: list[Any]
    loops: np.ndarray
    image: Any
    start_pose: np.ndarray | None


@dataclass
class JobResult:
    """`config` is the optimized chain (method "lcai") or, when `reason` is set, the unoptimized
    one; None only when no chain could be built. `clouds`: (k_s, 2) metres per submap, local frame."""

    trigger: Trigger
    config: Any
    clouds: list[np.ndarray]
    reason: str = ""
    seconds: float = 0.0
    loops_requested: int = 0
    extra: dict = field(default_factory=dict)


def run_job(job: Job, conf_cfg: Any = None, lcai_cfg: Any = None) -> JobResult:
    """Build the configuration of `job` and optimize it; never raises for bad input."""
    from hiermap.lcai.config import ConfigurationConfig, LcaiConfig
    from hiermap.lcai.configuration import build_configuration, submap_paths, with_loops
    from hiermap.lcai.optimize import optimize

    t0 = time.perf_counter()
    n_loops = int(np.asarray(job.loops).reshape(-1, 2).shape[0])
    try:
        conf, clouds = build_configuration(
            job.frames, job.labels, conf_cfg or ConfigurationConfig(), start_pose=job.start_pose
        )
        paths = submap_paths(job.frames, job.labels, start_pose=job.start_pose)  # on-road term (road.py)
    except HiermapError as exc:
        return JobResult(
            job.trigger, None, [], f"{type(exc).__name__}: {exc}", time.perf_counter() - t0, n_loops
        )
    conf = with_loops(conf, job.loops)
    try:
        res = optimize(conf, clouds, job.image, lcai_cfg or LcaiConfig(), paths=paths)
    except HiermapError as exc:
        return JobResult(
            job.trigger, conf, clouds, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0, n_loops
        )
    except Exception as exc:  # an optimizer bug must not take the service down; fall back and say so
        log.exception("LCAI optimizer failed on trigger %s", job.trigger)
        reason = f"internal {type(exc).__name__}: {exc}"
        return JobResult(job.trigger, conf, clouds, reason, time.perf_counter() - t0, n_loops)
    final = res.final
    if res.reason or not np.all(np.isfinite(np.asarray(final.poses, float))):
        return JobResult(
            job.trigger, conf, clouds, res.reason or "non-finite result", res.seconds["total"], n_loops
        )
    extra = {"loops_used": int(res.loops_used.shape[0])}
    return JobResult(job.trigger, final, clouds, "", time.perf_counter() - t0, n_loops, extra)


def _watch_parent(parent_pid: int) -> None:
    """In the child: exit as soon as the service process is gone (e.g. kill -9), no orphans."""
    import os

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)  # polling the parent's liveness, not synchronization
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class ProcessRunner:
    """Runs `run_job` in one spawned child process (no GIL shared with the service's main loop).

    A child that dies (killed, out of memory) breaks the pool: the job raises, and the next job gets
    a fresh pool. The child inherits niceness and the one-thread BLAS environment of the service.
    """

    def __init__(self, conf_cfg: Any = None, lcai_cfg: Any = None) -> None:
        self.conf_cfg, self.lcai_cfg = conf_cfg, lcai_cfg
        self._pool: Any = None  # spawned at the first job: a service that never gets an image has no child

    @staticmethod
    def _new_pool() -> Any:
        import multiprocessing
        import os
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_watch_parent,
            initargs=(os.getpid(),),
        )
        return pool

    def __call__(self, job: Job) -> JobResult:
        from concurrent.futures.process import BrokenProcessPool

        if self._pool is None:
            self._pool = self._new_pool()
        try:
            return self._pool.submit(run_job, job, self.conf_cfg, self.lcai_cfg).result()
        except BrokenProcessPool:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None  # the next job gets a fresh child
            raise

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


class LcaiWorker:
    """One daemon thread: take a coalesced trigger, build its job (`make_job`), run it, queue the result."""

    def __init__(
        self,
        make_job: Callable[[Trigger], Job | None],
        run: Callable[[Job], JobResult] = run_job,
        name: str = "lcai-worker",
    ) -> None:
        self.coalescer = Coalescer()
        self.results: queue.Queue[JobResult] = queue.Queue()
        self.errors = 0
        self._make_job = make_job
        self._run = run
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)
        self._thread.start()

    def submit(self, trigger: Trigger) -> None:
        self.coalescer.submit(trigger)

    def _main(self) -> None:
        while not self._stop.is_set():
            trigger = self.coalescer.take(0.2)
            if trigger is None:
                continue
            try:
                job = self._make_job(trigger)
                if job is not None:
                    self.results.put(self._run(job))
            except Exception:  # never let the worker thread die: count, log, go on
                self.errors += 1
                log.exception("LCAI worker failed on trigger %s", trigger)
            finally:
                self.coalescer.done(trigger)

    def close(self, timeout_s: float = 1.0) -> None:
        self._stop.set()
        closer = getattr(self._run, "close", None)
        if closer is not None:
            closer()
        self._thread.join(timeout_s)  # a long optimization is abandoned (daemon thread)
