"""LCAI in the distributed service, over a real loopback router with real processes.

A short run of the seeded synthetic block world (`hiermap.lcai.synthetic`, drifting odometry, its
top-view image) is written to an MCAP in a tmp dir and replayed through the whole pipeline, with a UAV
process serving the image. After the Bayes stage's confirmed loop, the lcai process must publish an
optimized `map/config` (method "lcai") at the loop's seq whose RMS vs ground truth (gt poses at the
submap starts, eq 4.56 over s ≥ 1) is below the odometry chain's, the submap clouds of that version
on `map/cloud/<id>`, answer `query/map` with it, and the other stages' outputs must equal the offline
pipeline bit for bit (LCAI runs in a worker thread of its own process, off the frame path).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace

import cv2
import numpy as np
import pytest

from schemas import codec
from schemas import messages as m
from services.catalog import PIPELINE
from services.compare import diff_outputs, recorded_messages
from services.launcher import start_system

pytestmark = pytest.mark.zenoh
LIMIT = 240  # the run's first confirmed loop events are at seq 68 and 234


@pytest.fixture(scope="module")
def blocks(tmp_path_factory: pytest.TempPathFactory):
    from hiermap.lcai.synthetic import SyntheticWorldConfig, make_world
    from schemas.recording import RecordingWriter

    w = make_world(SyntheticWorldConfig(laps=1))
    path = tmp_path_factory.mktemp("blocks") / "blocks.mcap"
    rec = RecordingWriter(str(path), foxglove=False)
    for fr in w.frames[:LIMIT]:
        rec.write_frame(fr)
    rec.write_image(w.image)
    rec.close()
    images = {}  # a blank image (bad input: falls back) and a blurred one (a new, valid image)
    blurred = cv2.GaussianBlur(w.image.pixels, (0, 0), 1.0)
    for name, pixels in (("blank", np.full_like(w.image.pixels, 200)), ("blurred", blurred)):
        images[name] = str(path.with_name(f"{name}.mcap"))
        rec = RecordingWriter(images[name], foxglove=False)
        rec.write_image(replace(w.image, pixels=pixels, source=name))
        rec.close()
    return str(path), w.frames[:LIMIT], images


def query_map(session) -> tuple[m.SubmapConfiguration, dict]:
    reply = next(r.ok for r in session.get("hiermap/ugv1/query/map", timeout=5) if r.ok is not None)
    return codec.decode(reply.payload.to_bytes(), m.SubmapConfiguration), json.loads(
        reply.attachment.to_bytes()
    )


def rms_m(poses: np.ndarray, gt: np.ndarray) -> float:
    d = np.asarray(poses)[1:, :2] - gt[1:, :2]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def test_confirmed_loop_gives_an_optimized_map_better_than_odometry(tmp_path, blocks, offline_reference):
    from hiermap.lcai.configuration import build_configuration, ground_truth_origins

    recording, frames, images = blocks
    out = tmp_path / "dist.mcap"
    got: list[tuple[m.SubmapConfiguration, float]] = []
    clouds: dict[tuple[int, int], m.SubmapCloud] = {}
    cond = threading.Condition()

    def on_config(sample) -> None:
        msg = codec.decode(sample.payload.to_bytes(), m.SubmapConfiguration)
        with cond:
            got.append((msg, time.monotonic()))
            cond.notify_all()

    def on_cloud(sample) -> None:
        msg = codec.decode(sample.payload.to_bytes(), m.SubmapCloud)
        with cond:
            clouds[(msg.version, msg.submap_id)] = msg

    extra = lambda name, v: ["-o", str(out)] if name == "recorder" else []  # noqa: E731
    with start_system(["ugv1"], log_dir=tmp_path / "logs", extra=extra) as system:
        s = system.session
        subs = [
            s.declare_subscriber("hiermap/ugv1/map/config", on_config),
            s.declare_subscriber("hiermap/ugv1/map/cloud/*", on_cloud),
        ]
        system.start_uav(recording)
        obs = system.observer
        obs.wait_for(
            lambda: obs.counter("ugv1/lcai", "has_image", 0) == 1,
            60,
            "lcai has the image",
            system.group.check,
        )
        system.start_service(
            "ingest", "ugv1", ["--replay", recording, "--rate", "max", "--wait-for", ",".join(PIPELINE)]
        )
        ref = offline_reference(recording, None)
        loops = [e.seq for e in ref["loop"] if e.kind == "confirmed" and not e.matched_vehicle]
        assert loops, "the replay has no confirmed loop: nothing to test"
        last_loop = max(loops)

        def optimized():
            return [c for c, _t in got if c.method == "lcai" and c.seq == last_loop]

        obs.wait_for(
            lambda: obs.belief_seq.get("ugv1", -1) >= LIMIT - 1, 120, "all beliefs", system.group.check
        )
        t_beliefs = time.monotonic()
        deadline = time.monotonic() + 120
        with cond:
            while not optimized():
                assert time.monotonic() < deadline, (
                    f"no lcai config at seq {last_loop}: {[(c.seq, c.method) for c, _ in got]}"
                )
                system.group.check()
                cond.wait(0.25)
        lcai = optimized()[-1]
        answered, info = query_map(s)
        with cond:
            newest_lcai = max(c.version for c, _ in got if c.method == "lcai")
        obs.wait_for(  # diag comes every 0.5 s: wait for one that counts the published results
            lambda: (
                obs.counter("ugv1/lcai", "lcai_published", 0) >= 1
                and obs.counter("ugv1/lcai", "last_seq") == LIMIT - 1
            ),
            30,
            "lcai diag after the optimum, every frame consumed",
            system.group.check,
        )
        d = obs.diag["ugv1/lcai"]
        diag_lcai = d.counters
        hot = f"lcai frame latency p50 {d.latency_p50_ms:.2f} ms, p99 {d.latency_p99_ms:.2f} ms"
        # a blank image: LcaiError -> the unoptimized chain of the trigger's state, the reason, no crash
        system.group.start(
            "uav2",
            [
                "service",
                "uav",
                "--vehicle",
                "uav2",
                "--connect",
                system.endpoint,
                "--recording",
                images["blank"],
            ],
        )
        obs.wait_for(
            lambda: obs.counter("ugv1/lcai", "lcai_fallbacks", 0) >= 1, 60, "fallback", system.group.check
        )
        _, info_blank = query_map(s)
        # a new valid image: re-optimized at the last seq consumed, trigger "image"
        system.group.start(
            "uav3",
            [
                "service",
                "uav",
                "--vehicle",
                "uav3",
                "--connect",
                system.endpoint,
                "--recording",
                images["blurred"],
            ],
        )
        obs.wait_for(
            lambda: query_map(s)[1].get("image_version") == 3, 90, "image re-optimization", system.group.check
        )
        by_image, info_image = query_map(s)
        for sub in subs:
            sub.undeclare()
    # the optimized chain of exactly the frames up to the loop's seq beats the odometry chain
    labels = ref["label"][: last_loop + 1]
    core_labels = [lb.to_core() for lb in labels]
    k = last_loop + 1
    odo, _ = build_configuration(frames[:k], core_labels, start_pose=frames[0].gt_pose)
    gt = ground_truth_origins(frames[:k], core_labels)
    assert np.array_equal(lcai.submap_ids, odo.submap_ids)
    assert np.all(np.isfinite(lcai.poses)) and np.isfinite(lcai.energy)
    e_lcai, e_odo = rms_m(lcai.poses, gt), rms_m(odo.poses, gt)
    assert e_lcai < e_odo, (e_lcai, e_odo)
    # versions only grow on the key; the query answers the newest optimized one, with its trigger
    versions = [c.version for c, _t in got]
    assert versions == sorted(versions) and len(set(versions)) == len(versions)
    assert answered.method == "lcai" and answered.version == newest_lcai
    assert info["method"] == "lcai" and info["seq"] == answered.seq and "loop" in info["trigger"]
    # the clouds of that version, one per submap
    assert {sid for ver, sid in clouds if ver == lcai.version} == set(lcai.submap_ids.tolist())
    assert diag_lcai["lcai_published"] >= 1 and diag_lcai["lcai_errors"] == 0
    fallback = [c for c, _t in got if c.method == "odometry" and c.version > lcai.version]
    assert fallback and all(np.all(np.isfinite(c.poses)) for c in fallback)
    assert (
        "LcaiError" in info_blank["last_reason"] and info_blank["version"] == lcai.version
    )  # still the optimum
    assert info_image["trigger"] == "image" and by_image.method == "lcai" and by_image.seq == LIMIT - 1
    assert by_image.version > max(c.version for c in fallback)
    gt_all = ground_truth_origins(frames, [lb.to_core() for lb in ref["label"]])
    odo_all, _ = build_configuration(
        frames, [lb.to_core() for lb in ref["label"]], start_pose=frames[0].gt_pose
    )
    assert rms_m(by_image.poses, gt_all) < rms_m(odo_all.poses, gt_all)
    # the other stages are unaffected: all beliefs came, and every stream equals the offline pipeline
    dist = recorded_messages(str(out))
    assert len(dist["belief"]) == LIMIT
    assert diff_outputs(ref, dist) == []
    lag = time.monotonic() - t_beliefs
    c = diag_lcai
    print(f"lcai rms {e_lcai:.2f} m vs odometry {e_odo:.2f} m; optimum {lag:.1f} s after the last belief")
    print(f"{hot}; runs {c['lcai_runs']}, coalesced {c['lcai_coalesced']}, last {c['lcai_last_ms']} ms")
