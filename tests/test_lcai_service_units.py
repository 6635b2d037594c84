"""LCAI in the service without zenoh: trigger coalescing, the exact trigger state, fallbacks.

The worker runs on a thread; a fake `run` that blocks on an event holds it busy, so the test decides
when triggers arrive relative to the running job (waits are conditions with deadlines, no sleeps).
"""

from __future__ import annotations

import queue
import threading

import numpy as np
import pytest

from services.lcai_worker import Coalescer, Job, JobResult, LcaiWorker, Trigger, run_job


def test_triggers_while_busy_coalesce_into_one_run_with_the_latest_state() -> None:
    started: list[Trigger] = []
    running: queue.Queue[Trigger] = queue.Queue()
    release = threading.Event()

    def run(job: Job) -> JobResult:
        started.append(job.trigger)
        running.put(job.trigger)
        assert release.wait(10)
        return JobResult(job.trigger, None, [])

    worker = LcaiWorker(
        lambda t: Job(t, [], [], np.zeros((0, 2), np.int64), None, None), run=lambda job: run(job)
    )
    try:
        worker.submit(Trigger(10, 1, "loop"))
        assert running.get(timeout=10) == Trigger(10, 1, "loop")  # the first job is running
        for t in (Trigger(20, 1, "loop"), Trigger(15, 2, "image"), Trigger(30, 2, "loop")):
            worker.submit(t)  # all while the first job runs
        release.set()
        results = [worker.results.get(timeout=10).trigger for _ in range(2)]
        assert results == started
        assert started == [Trigger(10, 1, "loop"), Trigger(30, 2, "image+loop")]
        assert worker.coalescer.coalesced == 2 and worker.coalescer.runs == 2
    finally:
        release.set()
        worker.close()


def test_the_seq_of_a_run_never_goes_back() -> None:
    c = Coalescer()
    c.submit(Trigger(50, 1, "image"))
    t = c.take(1.0)
    assert t == Trigger(50, 1, "image")
    c.done(t)
    c.submit(Trigger(30, 1, "loop"))  # a late loop event: its state is the newer chain, loops ≤ 50
    assert c.take(1.0) == Trigger(50, 1, "loop")
    assert c.take(0.01) is None  # busy: nothing more


def test_a_failing_job_is_counted_and_the_worker_keeps_going() -> None:
    failing: queue.Queue[int] = queue.Queue()

    def run(job: Job) -> JobResult:
        if job.trigger.seq == 1:
            failing.put(1)
            raise RuntimeError("boom")
        return JobResult(job.trigger, None, [])

    worker = LcaiWorker(lambda t: Job(t, [], [], np.zeros((0, 2)), None, None), run=run)
    try:
        worker.submit(Trigger(1, 1, "loop"))
        assert failing.get(timeout=10) == 1  # the first job ran (and raises) before the second is submitted
        worker.submit(Trigger(2, 1, "loop"))
        assert worker.results.get(timeout=10).trigger.seq == 2  # queued after the failed job was counted
        assert worker.errors == 1
    finally:
        worker.close()


@pytest.fixture(scope="module")
def world():
    from hiermap.lcai.synthetic import SyntheticWorldConfig, label_by_distance, make_world

    w = make_world(SyntheticWorldConfig(laps=1, seed=1))
    return w, label_by_distance(w.frames, 20.0)


def test_the_job_of_a_trigger_holds_exactly_the_state_up_to_its_seq(world) -> None:
    from schemas import messages as m
    from schemas.keys import Keys
    from services.lcai import LcaiStage
    from services.settings import ServiceSettings

    w, labels = world
    stage = LcaiStage(ServiceSettings(), Keys())
    stage.images[1] = w.image
    stage.image_version = 1
    half = 150  # 5 submaps: a quick optimization
    for fr, lb in zip(w.frames[:half], labels[:half], strict=True):
        stage.process(fr.seq, {"frame": m.Frame.from_core(fr), "label": m.Label.from_core(lb)})
    s = labels[half - 1].seq
    loop = m.LoopEvent(
        vehicle="ugv1",
        seq=s,
        kind="confirmed",
        query_node=0,
        matched_node=0,
        matched_submap=0,
        confidence=0.9,
    )
    stage.on_side("loop", loop)
    job_now = stage.make_job(Trigger(s - 5, 1, "loop"))
    for fr, lb in zip(w.frames[half:], labels[half:], strict=True):  # more frames arrive meanwhile
        stage.process(fr.seq, {"frame": m.Frame.from_core(fr), "label": m.Label.from_core(lb)})
    job_later = stage.make_job(Trigger(s - 5, 1, "loop"))
    assert [f.seq for f in job_later.frames] == [f.seq for f in job_now.frames] == list(range(s - 4))
    assert job_later.loops.shape == (0, 2)  # the loop at s is after the trigger's seq
    with_loop = stage.make_job(Trigger(s, 1, "loop"))
    assert with_loop.loops.tolist() == [[0, labels[half - 1].submap_id]]
    assert np.array_equal(with_loop.start_pose, w.frames[0].gt_pose)
    # the same job gives the same bytes (seeded GA), whenever it runs
    from hiermap.lcai.config import LcaiConfig

    quick = LcaiConfig(population=24, generations=15, snake_iterations=5)
    a, b = run_job(job_now, lcai_cfg=quick), run_job(job_later, lcai_cfg=quick)
    assert a.reason == "" and a.config.method == "lcai"
    assert np.array_equal(a.config.poses, b.config.poses) and a.config.energy == b.config.energy
    # ... and in the service's child process (spawned, one-thread BLAS as the service)
    from services.lcai_worker import ProcessRunner

    runner = ProcessRunner(lcai_cfg=quick)
    try:
        c = runner(job_later)
    finally:
        runner.close()
    assert np.array_equal(a.config.poses, c.config.poses) and a.config.energy == c.config.energy


def test_bad_image_falls_back_to_the_unoptimized_chain_with_a_reason(world) -> None:
    from dataclasses import replace

    w, labels = world
    k = len(w.frames) // 2
    blank = replace(w.image, pixels=np.full_like(w.image.pixels, 200))
    far = replace(w.image, origin_xy_m=np.asarray(w.image.origin_xy_m) + 5000.0)
    for image, words in ((blank, "image"), (far, "cover")):
        job = Job(
            Trigger(k, 1, "image"),
            w.frames[:k],
            labels[:k],
            np.zeros((0, 2), np.int64),
            image,
            w.frames[0].gt_pose,
        )
        res = run_job(job)
        assert words in res.reason and "LcaiError" in res.reason
        assert res.config.method == "odometry" and np.all(np.isfinite(res.config.poses))
        assert len(res.clouds) == res.config.poses.shape[0]
    # no image at all, or no frames: no job (nothing to publish)
    res = run_job(Job(Trigger(k, 1, "image"), w.frames[:k], labels[:k], np.zeros((0, 2)), None, None))
    assert res.reason and res.config.method == "odometry"


def test_loops_wait_for_their_frame_and_for_an_image_and_images_are_deduplicated(world) -> None:
    from schemas import messages as m
    from schemas.keys import Keys
    from services.lcai import LcaiStage
    from services.settings import ServiceSettings

    class FakeWorker:
        def __init__(self) -> None:
            self.triggers: list[Trigger] = []

        def submit(self, t: Trigger) -> None:
            self.triggers.append(t)

    w, labels = world
    stage = LcaiStage(ServiceSettings(), Keys())
    stage.worker = fake = FakeWorker()  # type: ignore[assignment]

    def feed(a: int, b: int) -> None:
        for fr, lb in zip(w.frames[a:b], labels[a:b], strict=True):
            stage.process(fr.seq, {"frame": m.Frame.from_core(fr), "label": m.Label.from_core(lb)})

    def loop(seq: int, kind: str = "confirmed", other: str = "") -> m.LoopEvent:
        return m.LoopEvent(
            vehicle="ugv1",
            seq=seq,
            kind=kind,
            query_node=0,
            matched_node=0,
            matched_submap=0,
            confidence=0.9,
            matched_vehicle=other,
        )

    feed(0, 20)
    stage.on_side("loop", loop(10))  # no image yet: nothing runs, the image's trigger will include it
    assert fake.triggers == []
    image = m.GeoImage.from_core(w.image, vehicle="uav1")
    stage.on_side("image", image)
    stage.on_side("image", image)  # the same image again (cache + live): ignored
    assert fake.triggers == [Trigger(19, 1, "image")]
    stage.on_side("loop", loop(30))  # ahead of the frames: waits for frame 30
    stage.on_side("loop", loop(30))  # duplicate (history + live)
    stage.on_side("loop", loop(31, kind="opened"))
    stage.on_side("loop", loop(32, other="ugv2"))  # another vehicle's map: not ours to close
    feed(20, 30)
    assert fake.triggers == [Trigger(19, 1, "image")]
    feed(30, 31)
    assert fake.triggers == [Trigger(19, 1, "image"), Trigger(30, 1, "loop")]
    assert [s for s, _ in stage.loops] == [10, 30] and stage.counts["loops_ignored"] == 1


def test_the_per_frame_compose_is_the_vectorized_one_bit_for_bit() -> None:
    """hiermap.se2.compose_one (scalar, the lcai chain's per-frame step) == compose (vectorized):
    along the Intel odometry chain and on random poses/increments across the ±pi wrap."""
    from hiermap.se2 import compose, compose_one
    from schemas.recording import read_frames

    frames = list(read_frames("recordings/intel.mcap"))
    fast = slow = np.asarray(frames[0].gt_pose, float)
    for f in frames[1:]:
        fast, slow = compose_one(fast, f.odom_delta), compose(slow, np.asarray(f.odom_delta, float))
        assert fast.tobytes() == slow.tobytes()
    rng = np.random.default_rng(7)
    a = rng.uniform(-50, 50, (5000, 3)) * [1, 1, 0.07]
    b = rng.normal(0, [0.5, 0.5, 1.0], (5000, 3))
    a[:100, 2], b[:100, 2] = np.pi - 1e-12, 1e-12  # at the wrap
    got = np.array([compose_one(x, y) for x, y in zip(a, b, strict=True)])
    assert got.tobytes() == np.array([compose(x, y) for x, y in zip(a, b, strict=True)]).tobytes()
