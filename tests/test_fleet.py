"""Cross-vehicle relocalization (hiermap.fleet) on a short two-route simulated world, and its CLI.

The world is the simulator's jungle (two vehicles, UGV 2 drives through part of UGV 1's area); every
figure asserted here is a property (better than the single-scan peer, events name ugv1 and are
right), not a golden number. Bad inputs must raise InputError naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hiermap.errors import ConfigError, InputError
from hiermap.fleet import CrossLocConfig, CrossVehicleLocalizer, ForeignMap
from hiermap.fleet.evaluation import cross_near, evaluate_fleet, node_correct, run_cross
from hiermap.fleet.merged import merge_configurations
from hiermap.types import SubmapConfiguration

TINY = {"length_m": 150, "world_size_m": 200, "junction_spacing_m": 60, "motion": {"rate_hz": 4}}


COMPUTE = """
import pickle, sys
from hiermap.pipeline import run_batch
from schemas.recording import read_frames
a, b = (list(read_frames(sys.argv[1], vehicle=v)) for v in ("ugv1", "ugv2"))
with open(sys.argv[2], "wb") as fh:
    pickle.dump((a, b, run_batch(a), run_batch(b)), fh)
"""
CLI = """
import sys
import typer
from hiermap.errors import HiermapError
from services.cli import collab, sim
app, bench = typer.Typer(), typer.Typer()
sim.register(app, bench)
collab.register(app, bench)
try:
    app(standalone_mode=False)
except HiermapError as exc:  # as services.cli.main: one line, exit 2
    print(f"error: {exc}", file=sys.stderr)
    sys.exit(2)
"""


def cli(*args: str) -> subprocess.CompletedProcess:
    from services.launcher import child_env

    return subprocess.run([sys.executable, "-c", CLI, *args], capture_output=True, text=True,
                          env=child_env(), timeout=300)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """The short two-route world written by `hiermap sim --vehicles 2` (one MCAP, both vehicles)."""
    d = tmp_path_factory.mktemp("fleet")
    (d / "tiny.json").write_text(json.dumps(TINY))
    r = cli("sim", "-o", str(d / "fleet.mcap"), "--vehicles", "2", "--config", str(d / "tiny.json"),
            "--no-foxglove")
    assert r.returncode == 0, r.stderr
    return d / "fleet.mcap"


@pytest.fixture(scope="module")
def fleet(recording):
    """Both vehicles' frames and pipeline outputs, computed in a child with one BLAS thread (the
    services' setting, `child_env`): multi-threaded BLAS on shared cores makes each rebuild 30x slower."""
    from services.launcher import child_env

    out = recording.with_suffix(".pkl")
    subprocess.run([sys.executable, "-c", COMPUTE, str(recording), str(out)], check=True, env=child_env(),
                   timeout=300)
    with open(out, "rb") as fh:
        return pickle.load(fh)


def test_ugv2_relocalizes_in_ugv1s_map_better_than_the_single_scan_peer(fleet) -> None:
    fa, fb, oa, ob = fleet
    res = evaluate_fleet(fa, fb, "ugv1", map_out=oa, query_out=ob)
    for r in ("3", "5"):
        block = res["radii"][r]
        assert block["n_revisits"] > 50  # the routes share a road
        assert block["ours"]["f1_max"] > block["eigen_nn_node"]["f1_max"]
        assert block["ours"]["pr_auc"] > block["eigen_nn_node"]["pr_auc"]
        assert block["confirmed_correct"] >= 1  # at least one confirmed cross loop is the right place
    assert res["events"]["confirmed"] >= 1
    json.dumps(res)  # JSON-ready


def test_events_name_ugv1_nodes_and_beliefs_are_normalised_and_deterministic(fleet) -> None:
    fa, fb, oa, ob = fleet
    run1 = run_cross(oa, fa, ob, fb, "ugv1")
    run2 = run_cross(oa, fa, ob, fb, "ugv1")
    assert run1.beliefs == run2.beliefs and run1.events == run2.events
    n_nodes = oa[-1].label.node_id + 1
    assert run1.events and all(e.matched_vehicle == "ugv1" for e in run1.events)
    assert all(0 <= e.matched_node < n_nodes for e in run1.events)
    for b in run1.beliefs:
        mass = b.p_unmapped + sum(p.prob for p in b.topk)
        assert mass <= 1 + 1e-9 and 0 <= b.p_unmapped <= 1
    # before UGV 1 published anything the query is in T^0 with certainty
    early = run_cross(oa[:1], fa[:1], ob[:20], fb[:20], "ugv1")
    assert all(b.p_unmapped == 1.0 and not b.relocalized for b in early.beliefs)


def test_live_timing_sees_only_the_map_published_so_far(fleet) -> None:
    fa, fb, oa, ob = fleet
    run = run_cross(oa, fa, ob, fb, "ugv1", timing="live")
    stamps_a = np.array([f.stamp_s for f in fa])
    for f, n in zip(fb, run.n_map_frames, strict=True):
        assert n == np.searchsorted(stamps_a, f.stamp_s, "right")
    near = cross_near(np.array([f.gt_pose for f in fb]), np.array([f.gt_pose for f in fa]), 3.0, 1.0,
                      run.n_map_frames)
    cols = np.arange(len(fa))[None, :]
    assert not (near & (cols >= run.n_map_frames[:, None])).any()  # nothing not yet recorded is a candidate
    assert all(b.node_id < 0 or b.node_id <= oa[n - 1].label.node_id
               for b, n in zip(run.beliefs, run.n_map_frames, strict=True) if n > 0)


def test_verification_lifts_the_curve_and_every_confirmed_cross_loop_is_right_in_both_timings(fleet) -> None:
    """Geometric verification against ugv1's scans (the default) against the appearance-only filter
    (verify.enabled=False): a better curve in both timings, a right cross loop in final timing and no
    wrong one in either, while the filter alone confirms a wrong place in live timing on this world."""
    fa, fb, oa, ob = fleet
    off = CrossLocConfig.model_validate({"verify": {"enabled": False}})
    for timing in ("final", "live"):
        on_res = evaluate_fleet(fa, fb, "ugv1", timing=timing, map_out=oa, query_out=ob)
        off_res = evaluate_fleet(fa, fb, "ugv1", off, timing=timing, map_out=oa, query_out=ob)
        for r in ("3", "5"):
            on, base = on_res["radii"][r], off_res["radii"][r]
            assert on["ours"]["f1_max"] > base["ours"]["f1_max"], (timing, r)
            assert on["ours"]["pr_auc"] > base["ours"]["pr_auc"], (timing, r)
            assert on["confirmed_correct"] == on["confirmed"], (timing, r)  # no wrong cross loop
        assert on_res["radii"]["3"]["confirmed"] >= (1 if timing == "final" else 0)
    # the appearance-only filter confirms a wrong place in live timing on this world
    assert off_res["radii"]["3"]["confirmed_correct"] < off_res["radii"]["3"]["confirmed"]


def test_with_verification_every_cross_loop_event_rests_on_a_strong_registration(fleet) -> None:
    """A cross loop hypothesis opens and is confirmed only at frames whose registration against ugv1's
    scans scored >= confirm_min_score and named that node; appearance alone opens nothing."""
    fa, fb, oa, ob = fleet
    cfg = CrossLocConfig()
    loc = CrossVehicleLocalizer(cfg)
    model = next(o.model for o in reversed(oa) if o.model is not None)  # ugv1's final map
    loc.update_foreign_map("ugv1", model, [o.label for o in oa], fa)
    kinds = []
    for f, o in zip(fb, ob, strict=True):
        belief, events = loc.step(f, o.label)
        ver = loc.last_verification
        assert ver is not None and ver.seq == f.seq
        for e in events:
            kinds.append(e.kind)
            if e.kind in ("opened", "confirmed"):
                assert ver.score >= cfg.confirm_min_score and e.matched_node == ver.node_id, e
                assert belief.hypothesis == ("open" if e.kind == "opened" else "confirmed")
    assert "confirmed" in kinds
    assert loc.verifier is not None and loc.verifier.n_stored == len(fa)


def test_cross_verifier_stores_the_peers_scans_whatever_order_frames_and_labels_arrive(fleet) -> None:
    from hiermap.fleet.verify import CrossVerifier

    fa, fb, oa, ob = fleet
    inline, labels_first = CrossVerifier(), CrossVerifier()
    for f, o in zip(fa, oa, strict=True):
        assert inline.add_peer_frame(f) and inline.add_peer_label(o.label)
    for o in oa:
        labels_first.add_peer_label(o.label)
    assert labels_first.n_stored == 0  # nothing to register until the scans are there
    for f in fa:
        labels_first.add_peer_frame(f)
    assert not labels_first.add_peer_frame(fa[0]) and not labels_first.add_peer_label(oa[0].label)
    assert inline.store.seqs == labels_first.store.seqs == [f.seq for f in fa]
    ref = run_cross(oa, fa, ob, fb, "ugv1")
    for f, b in list(zip(fb, ref.beliefs, strict=True))[::25]:
        x, y = inline.step(f, b), labels_first.step(f, b)
        assert (x.node_id, x.matched_seq, x.score, x.confidence) == (y.node_id, y.matched_seq, y.score,
                                                                       y.confidence)
        assert x.node_id < 0 or 0 <= x.node_id <= oa[-1].label.node_id
    assert CrossVerifier().step(fb[0], ref.beliefs[0]).node_id == -1  # no peer scan yet: nothing verified
    with pytest.raises(InputError, match="ranges_m must be 1-D"):
        CrossVerifier().add_peer_frame(dataclasses.replace(fa[0], ranges_m=fa[0].ranges_m[None]))
    with pytest.raises(InputError, match="node_id=-1"):
        CrossVerifier().add_peer_label(dataclasses.replace(oa[0].label, node_id=-1))


def test_node_correct_counts_a_node_right_only_when_it_holds_a_near_frame() -> None:
    near = np.array([[False, True, False], [False, False, False]])
    nodes = np.array([0, 0, 1])
    assert node_correct(near, np.array([0, 0]), nodes).tolist() == [True, False]
    assert node_correct(near, np.array([1, -1]), nodes).tolist() == [False, False]


def test_bad_inputs_raise_input_errors_naming_the_problem(fleet) -> None:
    fa, fb, oa, ob = fleet
    fm = ForeignMap("ugv1")
    fm.add_label(oa[0].label)
    assert not fm.add_label(oa[0].label)  # duplicate: ignored
    jump = dataclasses.replace(oa[1].label, node_id=5)
    with pytest.raises(InputError, match="node_id=5"):
        fm.add_label(jump)
    loc = CrossVehicleLocalizer()
    loc.update_foreign_map("ugv1", next(o.model for o in oa if o.model is not None), [o.label for o in oa])
    with pytest.raises(InputError, match="ugv2"):
        loc.update_foreign_map("ugv2")
    short = dataclasses.replace(fb[0], ranges_m=fb[0].ranges_m[:100])
    with pytest.raises(InputError, match="d=361"):
        loc.step(short, ob[0].label)
    loc.step(fb[0], ob[0].label)
    with pytest.raises(InputError, match="seq"):
        loc.step(fb[0], ob[0].label)
    with pytest.raises(InputError, match="timing"):
        run_cross(oa, fa, ob, fb, "ugv1", timing="soon")
    with pytest.raises(ValueError):
        CrossLocConfig(node_appearance="best")


def test_merged_map_is_the_union_of_the_vehicles_configurations() -> None:
    def conf(v: str, n: int, version: int, method: str = "odometry") -> SubmapConfiguration:
        return SubmapConfiguration(version=version, submap_ids=np.arange(n), poses=np.zeros((n, 3)),
                                   rel=np.zeros((max(n - 1, 0), 3)), rel_cov=np.zeros((max(n - 1, 0), 3, 3)),
                                   method=method, vehicle=v)

    merged = merge_configurations([conf("ugv1", 3, 1), conf("ugv1", 4, 2), conf("ugv2", 2, 1, "lcai")])
    assert merged["n_submaps"] == 6 and merged["vehicles"]["ugv1"]["version"] == 2
    assert merged["vehicles"]["ugv2"]["frame"] == "image" and not merged["common_frame"]
    with pytest.raises(InputError, match="vehicle"):
        merge_configurations([conf("", 1, 1)])


def test_eval_fleet_cli_on_a_simulated_recording(recording, tmp_path) -> None:
    out = tmp_path / "f.json"
    r = cli("eval-fleet", str(recording), "--json", str(out), "--plots", str(tmp_path / "p"))
    assert r.returncode == 0, r.stderr
    assert "ours" in r.stdout and "eigen_nn_node" in r.stdout
    res = json.loads(out.read_text())
    assert res["query_vehicle"] == "ugv2" and set(res["radii"]) == {"3", "5"}
    assert res["radii"]["3"]["ours"]["n_revisits"] == res["radii"]["3"]["n_revisits"] > 0
    assert (tmp_path / "p" / "fleet_pr.png").stat().st_size > 1000
    r = cli("eval-fleet", str(recording), "--timing", "soon")
    assert r.returncode == 2 and "--timing='soon'" in r.stderr and "Traceback" not in r.stderr
    r = cli("eval-fleet", str(recording), "--map-vehicle", "ugv7")
    assert r.returncode == 2 and "'ugv7'" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.zenoh
def test_crossloc_service_over_a_real_router_equals_offline(recording, fleet, tmp_path) -> None:
    """UGV 1's stages map its run; crossloc of UGV 2 joins late (catches UGV 1's map up from the
    producers' history), then UGV 2 drives: its cross beliefs and cross loop events (on ugv2/loop,
    naming ugv1) equal the offline localizer's against UGV 1's final map."""
    import threading
    import time

    from schemas import messages as m
    from services import wire
    from services.inbox import sample_items
    from services.launcher import start_system

    fa, fb, oa, ob = fleet
    ref = run_cross(oa, fa, ob, fb, "ugv1")
    got: dict[str, list] = {"loop": [], "belief": [], "verify": []}
    cond = threading.Condition()

    def collect(stream: str, cls: type):
        def on_sample(sample) -> None:  # noqa: ANN001
            # at --rate max a sample may be a batch of several seqs (schemas/batch.py)
            msgs = [wire.decode(p, e, cls) for p, e, _prev in sample_items(sample)]
            with cond:
                got[stream].extend(msgs)
                cond.notify_all()
        return on_sample

    def wait(pred, deadline_s: float, what: str, check) -> None:  # noqa: ANN001
        t_end = time.monotonic() + deadline_s
        with cond:
            while not pred():
                check()
                assert time.monotonic() < t_end, f"timed out waiting for {what}"
                cond.wait(0.2)

    with start_system(["ugv1", "ugv2"], services=("segmentation", "eigenspace", "bayes", "lcai"),
                      log_dir=tmp_path / "logs") as system:
        obs, check = system.observer, system.group.check
        sub = system.session.declare_subscriber
        subs = [sub("hiermap/ugv2/loop", collect("loop", m.LoopEvent)),
                sub("hiermap/ugv2/cross/ugv1/belief", collect("belief", m.Belief)),
                sub("hiermap/ugv2/cross/ugv1/verify", collect("verify", m.Verification))]
        system.start_service("ingest", "ugv1", ["--replay", str(recording), "--rate", "max"])
        obs.wait_for(lambda: obs.counter("ugv1/eigenspace", "last_seq") >= fa[-1].seq, 120, "ugv1 mapped",
                     check)
        system.start_service("crossloc", "ugv2", ["--peer", "ugv1"])  # `hiermap service crossloc`
        obs.wait_alive({"ugv2/crossloc"}, 120, check)
        system.start_service("ingest", "ugv2", ["--replay", str(recording), "--rate", "max"])
        wait(lambda: len(got["belief"]) >= len(fb) and len(got["verify"]) >= len(fb), 120,
             "cross beliefs and verifications of every ugv2 frame", check)
        # each vehicle's own chain (its lcai's submap configuration) is built in parallel: wait for it
        for v, last in (("ugv1", fa[-1].seq), ("ugv2", fb[-1].seq)):
            obs.wait_for(lambda v=v, last=last: obs.counter(f"{v}/lcai", "last_seq") >= last, 120,
                         f"{v}'s chain", check)
        from services.crossloc import fleet_map

        merged = fleet_map("hiermap", system.endpoint, timeout_s=10.0)
        for s in subs:
            s.undeclare()
    beliefs = sorted(got["belief"], key=lambda b: b.seq)
    assert [b.seq for b in beliefs] == [f.seq for f in fb]
    for b, r in zip(beliefs, ref.beliefs, strict=True):
        assert (b.node_id, b.prob, b.p_unmapped, b.confidence, b.hypothesis) == (
            r.node_id, r.prob, r.p_unmapped, r.confidence, r.hypothesis), b.seq
    # each frame's cross verification (ugv1's node / frame, ugv2's scan in that frame) as offline
    vers = sorted(got["verify"], key=lambda v: v.seq)
    assert len(ref.verifications) == len(fb) and [v.seq for v in vers] == [f.seq for f in fb]
    for v, r in zip(vers, ref.verifications, strict=True):
        assert (v.node_id, v.submap_id, v.matched_seq, v.score) == (
            r.node_id, r.submap_id, r.matched_seq, r.score), v.seq
        np.testing.assert_array_equal(v.T_matched_scan, r.T_matched_scan)
    assert any(v.matched_seq >= 0 and v.score > 0 for v in vers)  # some claims did register
    cross = [e for e in got["loop"] if e.matched_vehicle]
    assert cross and all(e.matched_vehicle == "ugv1" and e.vehicle == "ugv2" for e in cross)
    def key(e):  # noqa: ANN001, ANN202
        return e.seq, e.kind, e.matched_node

    assert [key(e) for e in cross] == [key(e) for e in ref.events]
    # the operator's merged view: both vehicles, their submap chains, ugv2's place in ugv1's map
    assert set(merged["vehicles"]) == {"ugv1", "ugv2"}
    assert merged["vehicles"]["ugv1"]["node"]["seq"] == fa[-1].seq
    assert merged["vehicles"]["ugv2"]["cross"]["ugv1"]["seq"] == fb[-1].seq
    n_sub = {v: o[-1].label.submap_id + 1 for v, o in (("ugv1", oa), ("ugv2", ob))}
    assert {v: x["n_submaps"] for v, x in merged["vehicles"].items()} == n_sub
    assert merged["n_submaps"] == sum(n_sub.values())
    assert [(c["seq"], c["matched_node"]) for c in merged["cross_loops"]] == [
        (e.seq, e.matched_node) for e in ref.events if e.kind == "confirmed"]


def test_crossloc_and_fleet_map_commands_teach_and_refuse_bad_settings() -> None:
    import typer
    from typer.testing import CliRunner

    from hiermap.errors import ConfigError
    from services.catalog import run_service
    from services.cli import collab

    def main(**settings: str) -> None:
        run_service("crossloc", **settings)

    app = typer.Typer()
    collab.register(app, typer.Typer())
    r = CliRunner().invoke(app, ["crossloc", "--help"])
    assert r.exit_code == 0 and "matched_vehicle" in r.output and "Example" in r.output
    r = CliRunner().invoke(app, ["fleet-map", "--help"])
    assert r.exit_code == 0 and "query/map" in r.output
    with pytest.raises(ConfigError, match="peer='ugv2' equals vehicle"):
        main(vehicle="ugv2", peer="ugv2")
    with pytest.raises(ConfigError, match="HIERMAP_PEER"):
        main(vehicle="ugv2", peer="ugv 1")


def test_both_vehicles_register_to_the_image_into_one_merged_map(fleet, recording) -> None:
    from hiermap.fleet.merged import register_fleet
    from hiermap.lcai.config import LcaiConfig
    from schemas.recording import read_images

    fa, fb, _, _ = fleet
    image = read_images(recording)[-1]
    out = register_fleet({"ugv1": fa, "ugv2": fb}, image, LcaiConfig(population=20, generations=15),
                         min_submap_m=30.0)
    merged = out["merged"]
    assert merged["common_frame"] and set(merged["vehicles"]) == {"ugv1", "ugv2"}
    assert merged["n_submaps"] == sum(v["n_submaps"] for v in out["vehicles"].values()) >= 4
    assert all(r["vehicle"] in ("ugv1", "ugv2") for r in merged["submaps"])
    # every origin lies on the image (its world frame), within a few metres of the truth
    h, w = image.pixels.shape[:2]
    xy = np.array([r["pose"][:2] for r in merged["submaps"]])
    x0, y0 = image.origin_xy_m
    assert ((xy[:, 0] >= x0) & (xy[:, 0] <= x0 + w * image.m_per_px)).all()
    assert ((xy[:, 1] <= y0) & (xy[:, 1] >= y0 - h * image.m_per_px)).all()
    assert np.isfinite(out["rms_fleet_lcai_m"]) and out["rms_fleet_lcai_m"] < 10.0


def test_lcai_idle_trigger_optimizes_a_paused_stream_without_own_loops(fleet, recording, monkeypatch) -> None:
    """HIERMAP_LCAI_IDLE_S (the fleet's choice for a vehicle without own loop closures): a paused frame
    stream triggers once at its last seq; a clock stub decides when the stream is paused."""
    import queue
    from types import SimpleNamespace

    from schemas import messages as m
    from schemas.keys import Keys
    from schemas.recording import read_images
    from services import lcai
    from services.lcai_worker import Coalescer, Trigger
    from services.settings import ServiceSettings

    _, fb, _, ob = fleet
    clock = SimpleNamespace(t=100.0)
    monkeypatch.setattr(lcai, "time", SimpleNamespace(monotonic=lambda: clock.t))
    image = m.GeoImage.from_core(read_images(recording)[-1], vehicle="uav1")

    def stage_with(idle: str) -> tuple[lcai.LcaiStage, list[Trigger]]:
        monkeypatch.setenv(lcai.IDLE_ENV, idle)
        stage = lcai.LcaiStage(ServiceSettings(vehicle="ugv2"), Keys(vehicle="ugv2"))
        got: list[Trigger] = []
        stage.worker = SimpleNamespace(submit=got.append, results=queue.Queue(), coalescer=Coalescer(),
                                       errors=0)  # type: ignore[assignment]
        stage.on_side("image", image)  # before any frame: no image trigger (nothing to optimize)
        return stage, got

    runtime = SimpleNamespace(diag=SimpleNamespace(extra={}))

    def feed(stage: lcai.LcaiStage, a: int, b: int) -> None:
        for f, o in zip(fb[a:b], ob[a:b], strict=True):
            stage.process(f.seq, {"frame": m.Frame.from_core(f, vehicle="ugv2"),
                                  "label": m.Label.from_core(o.label, vehicle="ugv2")})

    stage, got = stage_with("2")
    feed(stage, 0, 30)
    clock.t += 1.9
    stage.idle(runtime)
    assert got == []  # still streaming
    clock.t += 0.2
    stage.idle(runtime)
    stage.idle(runtime)
    assert got == [Trigger(fb[29].seq, 1, "idle")]  # once per pause
    feed(stage, 30, 40)
    clock.t += 2.5
    stage.idle(runtime)
    assert got[-1] == Trigger(fb[39].seq, 1, "idle") and len(got) == 2
    off, got_off = stage_with("0")  # the default: loops and images only
    feed(off, 0, 30)
    clock.t += 60
    off.idle(runtime)
    assert got_off == []
    monkeypatch.setenv(lcai.IDLE_ENV, "soon")
    with pytest.raises(ConfigError, match="HIERMAP_LCAI_IDLE_S='soon'"):
        lcai.LcaiStage(ServiceSettings(vehicle="ugv2"), Keys(vehicle="ugv2"))


def test_fleet_expectations_name_what_is_unmet() -> None:
    from types import SimpleNamespace

    from services.crossloc import FleetExpectation, unmet

    def conf(v: str, method: str, n: int) -> SubmapConfiguration:
        return SubmapConfiguration(version=1, submap_ids=np.arange(n), poses=np.zeros((n, 3)),
                                   rel=np.zeros((n - 1, 3)), rel_cov=np.zeros((n - 1, 3, 3)), method=method,
                                   vehicle=v)

    def merged(method2: str, cross_submap: int, map_seq2: int) -> dict:
        out = merge_configurations([conf("ugv1", "lcai", 5), conf("ugv2", method2, 4)])
        for v, last, seq in (("ugv1", 99, 99), ("ugv2", 49, map_seq2)):
            out["vehicles"][v].update(last_frame_seq=last, map_seq=seq)
        out["cross_loops"] = [{"vehicle": "ugv2", "matched_vehicle": "ugv1", "matched_submap": cross_submap,
                               "kind": "confirmed"}]
        return out

    expect = FleetExpectation(("ugv1", "ugv2"), (("ugv2", "ugv1"),), common_frame=True, done=True)
    nodes = {"ugv1": SimpleNamespace(seq=99), "ugv2": SimpleNamespace(seq=49)}
    assert unmet(merged("lcai", 3, 49), expect, nodes) == []
    missing = unmet(merged("odometry", 7, 30), expect, {**nodes, "ugv1": "query node: no bayes service"})
    assert any("ugv1: `hiermap query node` did not answer" in s for s in missing)
    assert any("ugv2: map not in the image frame (method 'odometry')" in s for s in missing)
    assert any("no confirmed cross loop naming a submap of ugv1's map" in s for s in missing)
    assert "the merged map is not in one common (image) frame" in missing
    late = unmet(merged("lcai", 3, 30), expect, {**nodes, "ugv2": SimpleNamespace(seq=40)})
    assert late == ["ugv2: node answer at seq 40, replay ends at 49",
                    "ugv2: image-registered map at seq 30, replay ends at 49"]


def test_up_crossloc_pairs_are_validated() -> None:
    from services.up import parse_crossloc

    assert parse_crossloc("ugv2:ugv1", ["ugv1", "ugv2"]) == [("ugv2", "ugv1")]
    assert parse_crossloc(None, ["ugv1"]) == []
    for bad in ("ugv2", "ugv2:ugv2", "ugv3:ugv1", "ugv2:"):
        with pytest.raises(InputError, match=f"--crossloc '{bad}': give VEHICLE:PEER"):
            parse_crossloc(bad, ["ugv1", "ugv2"])


def test_up_cli_crossloc_option_rejects_a_bad_pair_before_starting_anything() -> None:
    rec = str(Path(__file__).resolve().parents[1] / "recordings" / "fleet.mcap")
    argv = ["up", "--replay", rec, "--vehicles", "ugv1,ugv2", "--crossloc", "ugv3:ugv1"]
    res = subprocess.run([sys.executable, "-m", "services.cli", *argv], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2, res.stderr
    assert "--crossloc 'ugv3:ugv1': give VEHICLE:PEER" in res.stderr and "Traceback" not in res.stderr


UP = """
import json, sys
from services.up import run_up
s = run_up(sys.argv[1], "ugv1,ugv2", crossloc="ugv2:ugv1", log_dir=sys.argv[2])
print("SUMMARY " + json.dumps(s))
"""


@pytest.mark.slow  # ~50 s: 16 processes, both routes of the bundled fleet recording in full
@pytest.mark.zenoh
def test_up_runs_crossloc_after_the_peer_mapped(tmp_path) -> None:
    """`run_up(..., crossloc="ugv2:ugv1")` (hiermap up): UGV 1 replays to its end, then UGV 2, whose
    crossloc confirms cross loops in UGV 1's map and the summary counts them (UGV 1 has no crossloc)."""
    from services.launcher import child_env

    fleet_mcap = Path(__file__).resolve().parents[1] / "recordings" / "fleet.mcap"
    out = subprocess.run([sys.executable, "-c", UP, str(fleet_mcap), str(tmp_path / "logs")],
                         capture_output=True, text=True, env=child_env(), timeout=400)
    line = next((x for x in out.stdout.splitlines() if x.startswith("SUMMARY ")), None)
    assert line is not None, out.stdout + out.stderr
    summary = json.loads(line[len("SUMMARY "):])
    assert summary["ugv1"]["frames"] == 539 and summary["ugv2"]["frames"] == 479
    assert summary["ugv2"]["cross_loops_ugv1"] >= 1
    assert "cross_loops_ugv1" not in summary["ugv1"]
