"""Multi-process integration tests of the distributed service over a real loopback router.

Each test starts the router and the stages as separate OS processes (`services.launcher`), replays
the first frames of a bundled real recording (ACES, Radish) and compares what the recorder
journaled with the offline pipeline (`run_batch`) bit for bit. Waits are conditions with deadlines.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from services.catalog import PIPELINE
from services.compare import STREAMS, diff_outputs, recorded_messages
from services.launcher import System, child_env, start_system
from services.stage import BLOCK

pytestmark = pytest.mark.zenoh
REC = str(Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap")


def recorder_args(out: Path):
    return lambda name, vehicle: ["-o", str(out)] if name == "recorder" else []


def wait_done(system: System, vehicle: str = "ugv1", deadline_s: float = 120.0) -> None:
    obs = system.observer
    obs.wait_for(
        lambda: obs.counter(f"{vehicle}/ingest", "done", 0) == 1,
        deadline_s,
        "ingest done",
        system.group.check,
    )
    last = obs.counter(f"{vehicle}/ingest", "last_frame_seq")
    t_end = time.monotonic() + 60
    for suffix in ("belief", "verify"):  # verify trails the beliefs (off the hot path): wait for both
        while True:
            b = obs.history_last(vehicle, suffix)
            if b is not None and b.seq >= last:
                break
            assert time.monotonic() < t_end, f"recorder never journaled the last {suffix}"
            with obs.cond:
                obs.cond.wait(0.1)


def wait_belief(system: System, seq: int, vehicle: str = "ugv1", deadline_s: float = 60.0) -> None:
    obs = system.observer
    obs.wait_for(
        lambda: obs.belief_seq.get(vehicle, -1) >= seq, deadline_s, f"belief seq {seq}", system.group.check
    )


def test_rate_max_equals_offline_and_serves_late_joiners(tmp_path, offline_reference) -> None:
    limit = 300
    out = tmp_path / "dist.mcap"
    with start_system(["ugv1"], log_dir=tmp_path / "logs", extra=recorder_args(out)) as system:
        system.start_service(
            "ingest",
            "ugv1",
            ["--replay", REC, "--rate", "max", "--limit", str(limit), "--wait-for", ",".join(PIPELINE)],
        )
        wait_done(system)
        ref = offline_reference(REC, limit)
        # late joiner: a fresh session gets the current model and belief at once (no rebuild needed)
        model = system.observer.latest("hiermap/ugv1/eigen/model")
        belief = system.observer.latest("hiermap/ugv1/belief")
        assert model == ref["eigen/model"][-1]
        assert belief == ref["belief"][-1]
        assert system.observer.latest("hiermap/ugv1/verify") == ref["verify"][-1]
        # operator commands against the live system
        q = subprocess.run(
            [sys.executable, "-m", "services.cli", "query", "node", "--connect", system.endpoint],
            capture_output=True,
            text=True,
            timeout=60,
            env=child_env(),
        )
        assert q.returncode == 0, q.stderr
        b, v = ref["belief"][-1], ref["verify"][-1]
        assert f"node {b.node_id} submap {b.submap_id}" in q.stdout and f"seq {b.seq}" in q.stdout
        what = f"node {v.node_id}" if v.node_id >= 0 else "nothing to verify"
        assert f"verified at seq {v.seq}: {what}, score {v.score:.3f}" in q.stdout
        st = subprocess.run(
            [sys.executable, "-m", "services.cli", "status", "--json", "--connect", system.endpoint],
            capture_output=True,
            text=True,
            timeout=60,
            env=child_env(),
        )
        assert st.returncode == 0, st.stderr
        status = json.loads(st.stdout)
        for name in ("ingest", "segmentation", "eigenspace", "bayes", "verify", "lcai", "recorder"):
            assert status[f"ugv1/{name}"]["alive"]
        assert status["ugv1/bayes"]["counters"]["processed"] == limit
        verify = status["ugv1/verify"]["counters"]
        assert verify["processed"] == verify["published_verification"] == limit
        assert verify["verified"] == sum(v.node_id >= 0 for v in ref["verify"]) > 0
        assert status["ugv1/ingest"]["counters"]["done"] == 1
        # at --rate max the ingest sends its window in batches and the stages drain several seqs at
        # once (schemas/batch.py): batches went through every hop, and no chain had to be repaired
        # from history (a batch that lost or reordered a message would break a chain: repairs > 0)
        counters = {name: status[f"ugv1/{name}"]["counters"] for name in (*PIPELINE, "ingest")}
        assert counters["ingest"].get("batches_frame", 0) > 0
        assert counters["segmentation"].get("batches_label", 0) > 0
        hot = ("segmentation", "eigenspace", "bayes")
        assert all(counters[n].get("batches_received", 0) > 0 for n in hot)
        assert {n: c.get("repairs", 0) for n, c in counters.items()} == {n: 0 for n in counters}
        # the same burst made verify hold its queue (services/verify.py, BurstGate) and work it off
        # once the beliefs stopped: its verifications above are still exactly the offline ones
        assert verify["bursts_deferred"] >= 1 and verify["deferred_ms_total"] > 0
        # the lcai map query: the unoptimized chain over every submap so far
        config = system.observer.latest("hiermap/ugv1/query/map")
        n_submaps = ref["label"][-1].submap_id + 1
        assert np.array_equal(config.submap_ids, np.arange(n_submaps)) and config.rel.shape == (
            n_submaps - 1,
            3,
        )
        # history range query on the recorder
        from services.observe import history

        got = history(system.session, "hiermap/ugv1/query/history", "label", first=10, last_seq=14)
        assert got == ref["label"][10:15]
        h = subprocess.run(
            [
                sys.executable,
                "-m",
                "services.cli",
                "query",
                "history",
                "--key",
                "belief",
                "--last",
                "2",
                "--connect",
                system.endpoint,
            ],
            capture_output=True,
            text=True,
            timeout=60,
            env=child_env(),
        )
        assert h.returncode == 0, h.stderr
        assert [json.loads(line)["seq"] for line in h.stdout.splitlines()] == [limit - 2, limit - 1]
    dist = recorded_messages(str(out))
    assert diff_outputs(ref, dist) == []
    assert len(dist["belief"]) == len(dist["verify"]) == limit
    # the recorder's file has the offline runner's channel names and schemas for the same streams
    from schemas.recording import recording_info

    off = tmp_path / "offline_run.mcap"
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "run", REC, "-o", str(off), "--limit", str(limit)],
        capture_output=True, text=True, timeout=300, env=child_env(),
    )
    assert run.returncode == 0, run.stderr

    def channels(path: Path) -> dict[str, str]:
        wanted = {f"hiermap/ugv1/{s}" for s in ("frame", *STREAMS)}
        return {t: c["schema"] for t, c in recording_info(path)["channels"].items() if t in wanted}

    assert channels(out) == channels(off) and channels(off)["hiermap/ugv1/verify"] == "hiermap.Verification/1"


def test_finite_rate_equals_offline(tmp_path, offline_reference) -> None:
    limit = 120
    out = tmp_path / "dist.mcap"
    with start_system(["ugv1"], log_dir=tmp_path / "logs", extra=recorder_args(out)) as system:
        system.start_service(
            "ingest",
            "ugv1",
            ["--replay", REC, "--hz", "120", "--limit", str(limit), "--wait-for", ",".join(PIPELINE)],
        )
        wait_done(system)
        ingest = system.observer.diag["ugv1/ingest"]
        assert ingest.counters["replay_ms"] >= 1000 * (limit - 1) / 120 * 0.95  # really paced
    assert diff_outputs(offline_reference(REC, limit), recorded_messages(str(out))) == []


def test_kill_minus_9_and_restart_of_each_stage(tmp_path, offline_reference) -> None:
    limit = 300
    out = tmp_path / "dist.mcap"
    with start_system(["ugv1"], log_dir=tmp_path / "logs", extra=recorder_args(out)) as system:
        system.start_service(
            "ingest",
            "ugv1",
            [
                "--replay",
                REC,
                "--hz",
                "150",
                "--window",
                "16",
                "--limit",
                str(limit),
                "--wait-for",
                ",".join(PIPELINE),
            ],
        )
        stages = ("segmentation", "eigenspace", "bayes", "verify", "lcai", "recorder", "ingest")
        for i, name in enumerate(stages):
            wait_belief(system, 30 * (i + 1))
            system.kill(f"ugv1/{name}")
            system.restart(f"ugv1/{name}")
        wait_done(system)
    dist = recorded_messages(str(out))
    assert diff_outputs(offline_reference(REC, limit), dist) == []
    # lcai recovered too: one configuration per submap, the last one holds every submap in order
    configs = [
        msg
        for key, _s, msg in __import__("schemas.recording", fromlist=["read_messages"]).read_messages(
            str(out), keys=["hiermap/ugv1/map/config"]
        )
    ]
    n_submaps = dist["label"][-1].submap_id + 1
    assert len({c.seq for c in configs}) == n_submaps
    assert np.array_equal(max(configs, key=lambda c: c.seq).submap_ids, np.arange(n_submaps))


def test_bad_payloads_are_rejected_and_outputs_stay_clean(tmp_path, offline_reference) -> None:
    from schemas import codec
    from schemas import messages as m

    limit = 150
    out = tmp_path / "dist.mcap"
    ref = offline_reference(REC, limit)
    far = 10**6
    with start_system(["ugv1"], log_dir=tmp_path / "logs", extra=recorder_args(out)) as system:
        # forged FIRST messages on the frame key, before the real replay: a 90-beam frame at a
        # far-future seq with a plausible chain link (every joiner holds it, none ever consumes it, so
        # it must not become the size reference: before, it did and every real frame was refused),
        # and one without a link (refused on receipt). Sent and received before the ingest starts.
        s, obs = system.session, system.observer
        first = m.Frame.model_validate(ref_frame(0))
        forged = first.model_copy(update={"seq": far, "ranges_m": first.ranges_m[:90]})
        enc_frame = codec.encoding_string(m.Frame)
        s.put("hiermap/ugv1/frame", codec.encode(forged), encoding=enc_frame,
              attachment=str(far - 1).encode(), congestion_control=BLOCK)
        s.put("hiermap/ugv1/frame", codec.encode(forged.model_copy(update={"seq": far + 1})),
              encoding=enc_frame, congestion_control=BLOCK)
        frame_consumers = ("segmentation", "eigenspace", "verify", "lcai", "recorder")
        obs.wait_for(
            lambda: all(obs.counter(f"ugv1/{n}", "received", 0) >= 2 for n in frame_consumers),
            30,
            "the forged frames received",
            system.group.check,
        )
        system.start_service(
            "ingest",
            "ugv1",
            [
                "--replay",
                REC,
                "--hz",
                "150",
                "--window",
                "8",
                "--limit",
                str(limit),
                "--wait-for",
                ",".join(PIPELINE),
            ],
        )
        # past the first real model (and eigenframe): the stages' guards take a stream's size
        # reference from the first message they consume in seq order, so for them a forged model
        # arriving first would be harmless; the recorder has no joiner and keeps a forged message that
        # arrives before any real one of its key (next to the real stream, services/recorder.py),
        # which would then show in the recorded eigen/model stream
        wait_belief(system, max(20, int(ref["eigen/model"][0].seq) + 1))
        future = 100  # a seq not yet processed: a bad message must not take the real one's place
        frame, label = m.Frame.model_validate(ref_frame(future)), ref["label"][future]
        eig, model = ref["eigen/frame"][future], ref["eigen/model"][-1]
        enc = {c: codec.encoding_string(c) for c in (m.Frame, m.Label, m.EigenFrame, m.EigenModel)}
        bad: dict[str, list[tuple[bytes, str]]] = {
            "frame": [
                (b"\x00garbage", enc[m.Frame]),
                (codec.encode(label), enc[m.Label]),  # wrong schema
                (codec.encode(frame), enc[m.Frame].replace("/1", "/9")),  # wrong version
                (
                    codec.encode(frame.model_copy(update={"ranges_m": frame.ranges_m[:90]})),
                    enc[m.Frame],
                ),  # size
                (nan_payload(codec.encode(frame)), enc[m.Frame]),  # NaN odometry
                (codec.encode(frame.model_copy(update={"vehicle": "ugv9"})), enc[m.Frame]),  # other vehicle
            ],
            "label": [(b"HMW1\xff\xff\xff\xff", enc[m.Label]), (codec.encode(frame), enc[m.Frame])],
            "eigen/frame": [
                (b"", enc[m.EigenFrame]),
                (codec.encode(eig.model_copy(update={"w": eig.w[:-1]})), enc[m.EigenFrame]),
            ],
            "belief": [
                (b"\x01", codec.encoding_string(m.Belief)),
                (
                    codec.encode(ref["belief"][future].model_copy(update={"vehicle": "ugv9"})),
                    codec.encoding_string(m.Belief),
                ),
            ],
            "verify": [  # only the recorder consumes it
                (b"HMW1", codec.encoding_string(m.Verification)),
                (
                    codec.encode(ref["verify"][future].model_copy(update={"vehicle": "ugv9"})),
                    codec.encoding_string(m.Verification),
                ),
            ],
            "eigen/model": [
                (b"x" * 64, enc[m.EigenModel]),
                (
                    codec.encode(
                        model.model_copy(
                            update={
                                "seq": future,
                                "version": 999,
                                "mean": model.mean[:-2],
                                "basis": model.basis[:-2],
                            }
                        )
                    ),
                    enc[m.EigenModel],
                ),
            ],
        }
        # batch envelopes (schemas/batch.py): a bad one on every input key is rejected whole
        # (`rejected.batch`); a well-formed one whose items are garbage loses each item (`decode`)
        from schemas import batch

        bad_env = b"HMB1" + (70).to_bytes(4, "little")  # count 70 > MAX_BATCH_COUNT
        for suffix, cls in (("frame", m.Frame), ("label", m.Label), ("eigen/frame", m.EigenFrame),
                            ("belief", m.Belief)):
            bad[suffix].append((bad_env, batch.batch_encoding(codec.encoding_string(cls))))
        bad["frame"].append(
            (batch.pack([(future - 1, b"HMW1" + bytes(8)), (future, b"\x00" * 12)]),
             batch.batch_encoding(enc[m.Frame]))
        )
        for suffix, payloads in bad.items():
            for payload, encoding in payloads:
                s.put(f"hiermap/ugv1/{suffix}", payload, encoding=encoding, congestion_control=BLOCK)
        wait_done(system)
        from services.observe import collect_status

        status = collect_status(s, "hiermap", 2.0)
        rejected = {k.split("/")[1]: sum(e["diag"].rejected.values()) for k, e in status.items() if e["diag"]}
        assert rejected["segmentation"] >= 6 + 3  # every bad frame (+ the bad batch, its 2 items)
        assert rejected["eigenspace"] >= 6 + 2 + 3 + 1  # bad frames and bad labels
        assert rejected["bayes"] >= 2 + 2 + 2 + 2  # bad labels, eigenframes, models
        assert rejected["verify"] >= 6 + 2 + 2 + 3 + 1 + 1  # bad frames, labels, beliefs
        assert rejected["recorder"] >= 10 + 4
        assert rejected["ingest"] >= 2 + 1  # its credit-window input
        want = {"segmentation": 1, "eigenspace": 2, "bayes": 2, "verify": 3, "recorder": 4, "ingest": 1}
        batches = {k.split("/")[1]: e["diag"].rejected.get("batch", 0)
                   for k, e in status.items() if e["diag"]}
        assert {n: batches[n] for n in want} == want
        assert all(e["alive"] for k, e in status.items() if k != "ugv1/uav")
        for name in ("segmentation", "eigenspace", "verify", "lcai"):  # the forged far frame: held
            counters = status[f"ugv1/{name}"]["diag"].counters
            assert (counters["waiting_seq"], counters["pending"]) == (far, 1), name
    assert diff_outputs(ref, recorded_messages(str(out))) == []
    from schemas.recording import read_frames

    assert [f.seq for f in read_frames(out)] == [*range(limit), far, far + 1]  # next to, not instead of


def ref_frame(seq: int) -> dict:
    from schemas import messages as m
    from schemas.recording import read_frames

    f = list(read_frames(REC))[seq]
    return m.Frame.from_core(f).model_dump()


def nan_payload(payload: bytes) -> bytes:
    """The frame's odom_delta array (3 float64) with a NaN: find it by its bytes and overwrite."""
    from schemas import codec
    from schemas import messages as m

    frame = codec.decode(payload, m.Frame)
    raw = frame.odom_delta.tobytes()
    i = payload.rindex(raw)
    return payload[:i] + np.array([np.nan, 0, 0]).tobytes() + payload[i + len(raw) :]


def test_up_cli_two_vehicles_replays_summarises_and_records(tmp_path, offline_reference) -> None:
    limit = 80
    out = tmp_path / "up.mcap"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--replay",
            REC,
            "--vehicles",
            "ugv1,ugv2",
            "--limit",
            str(limit),
            "--record",
            str(out),
            "--log-dir",
            str(tmp_path / "logs"),
            "--timeout",
            "120",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        env=child_env(),
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "summary" in res.stderr and "ugv2" in res.stderr
    # a pipe is 80 columns wide: the tables get their own width, so no heading or name is folded
    assert "loops confirmed" in res.stderr and "segmentation" in res.stderr and "eigenspace" in res.stderr
    assert "frame published → belief received" in res.stderr  # what the latency columns measure
    ref = offline_reference(REC, limit)
    assert diff_outputs(ref, recorded_messages(str(out))) == []
    ugv2 = recorded_messages(str(tmp_path / "up-ugv2.mcap"), vehicle="ugv2")
    as_ugv1 = {k: [x.model_copy(update={"vehicle": "ugv1"}) for x in v] for k, v in ugv2.items()}
    assert diff_outputs(ref, as_ugv1) == []


def test_one_stage_against_the_router_fixture_scripted_frames(zenoh_router) -> None:
    """A single segmentation process fed a scripted list of frames (with the chain attachment) must
    answer exactly the labels of the in-process Segmenter, serve the latest label, and stop on SIGINT."""
    import signal
    import threading

    import zenoh

    from hiermap.segmentation import Segmenter
    from schemas import codec
    from schemas import messages as m
    from schemas.recording import read_frames
    from services.inbox import sample_items
    from services.session import open_session, zenoh_config

    frames = list(read_frames(REC))[:40]
    segmenter = Segmenter()
    expected = [m.Label.from_core(segmenter.step(f)) for f in frames]
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "service", "segmentation", "--connect", zenoh_router],
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        with open_session(zenoh_config(connect=zenoh_router)) as s:
            got: list = []
            cond = threading.Condition()

            def on_label(sample: zenoh.Sample) -> None:  # a batch of labels when several were ready
                labels = [codec.decode(p, m.Label) for p, _enc, _prev in sample_items(sample)]
                with cond:
                    got.extend(labels)
                    cond.notify_all()

            sub = s.declare_subscriber("hiermap/ugv1/label", on_label)
            t_end = time.monotonic() + 60
            while not any(r.ok for r in s.liveliness().get("hiermap/ugv1/alive/segmentation", timeout=1.0)):
                assert proc.poll() is None and time.monotonic() < t_end, "segmentation never came up"
            pub = s.declare_publisher("hiermap/ugv1/frame", congestion_control=zenoh.CongestionControl.BLOCK)
            for prev, f in zip([-1] + [f.seq for f in frames[:-1]], frames, strict=True):
                pub.put(
                    codec.encode(m.Frame.from_core(f)),
                    encoding=codec.encoding_string(m.Frame),
                    attachment=str(prev).encode(),
                )
            with cond:
                assert cond.wait_for(lambda: len(got) >= len(frames), 60), f"{len(got)} labels"
            assert got == expected
            latest = [r.ok for r in s.get("hiermap/ugv1/label", timeout=5) if r.ok is not None]
            assert codec.decode(latest[0].payload.to_bytes(), m.Label) == expected[-1]
            sub.undeclare()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_uav_image_reaches_lcai_and_late_joiners(tmp_path) -> None:
    from schemas.recording import read_images

    jungle = str(Path(REC).with_name("jungle.mcap"))
    with start_system(["ugv1"], log_dir=tmp_path / "logs", services=("lcai",)) as system:
        system.start_uav(jungle)
        obs = system.observer
        obs.wait_for(
            lambda: obs.counter("ugv1/lcai", "has_image", 0) == 1,
            60,
            "lcai has the image",
            system.group.check,
        )
        late = obs.latest("hiermap/uav/uav1/image").to_core()  # a late joiner: served from the cache
        original = read_images(jungle)[0]
        assert np.array_equal(late.pixels, original.pixels)
        assert np.array_equal(late.origin_xy_m, original.origin_xy_m) and late.m_per_px == original.m_per_px


def test_bench_pipeline_smoke() -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "bench",
            "pipeline",
            REC,
            "--limit",
            "60",
            "--latency-frames",
            "30",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=child_env(),
    )
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout)
    assert out["throughput"]["frames"] == 60 and out["latency"]["latency_count"] >= 29
    # the rate after the first tenth of the frames is acked; None when all 60 were acked with it
    steady = out["throughput"]["steady_fps"]
    assert steady is None or steady > 0, steady
    assert out["offline"]["fps"] > 0 and out["ratio"] == pytest.approx(
        out["throughput"]["fps"] / out["offline"]["fps"]
    )
    assert 0 < out["latency"]["latency_p50_ms"] <= out["latency"]["latency_p99_ms"]
    assert out["offline_without_verify"]["frames"] == 60
    assert out["ratio_without_verify"] == pytest.approx(
        out["throughput"]["fps"] / out["offline_without_verify"]["fps"]
    )
    for run in ("throughput", "latency"):  # the verify stage, measured apart from the hot path
        ver = out[run]["verify"]
        assert ver["fps"] > 0 and ver["tail_s"] >= 0 and ver["max_lag_frames"] >= 0
        assert 0 < ver["latency_p50_ms"] <= ver["latency_p99_ms"] and ver["step_ms"] > 0
