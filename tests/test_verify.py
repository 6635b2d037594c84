"""Geometric verification (hiermap.verify): registration invariants on seeded synthetic scans, bad
input, determinism, the pipeline hook, and a small real-data check on the first Intel frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from hiermap.benchmarks.synthetic import loop_frames
from hiermap.pipeline import HierMapper, PipelineConfig, run_batch
from hiermap.segmentation import FrameRejected
from hiermap.types import NO_NODE, Belief, Frame, Label, NodeProb
from hiermap.verify import Verifier, VerifyConfig

REPO = Path(__file__).resolve().parents[1]


# ---- a tiny seeded 2D world of wall segments and a 180° ray caster --------------------------------
def _world(seed: int) -> np.ndarray:
    """(n, 4) segments x0, y0, x1, y1: a 24 x 14 m room and 10 random boxes (seeded)."""
    rng = np.random.default_rng(seed)
    w, h = 24.0, 14.0
    segs = [(0, 0, w, 0), (w, 0, w, h), (w, h, 0, h), (0, h, 0, 0)]
    for _ in range(10):
        cx, cy = rng.uniform(2, w - 2), rng.uniform(2, h - 2)
        sx, sy = rng.uniform(0.3, 1.5, 2)
        segs += [(cx - sx, cy - sy, cx + sx, cy - sy), (cx + sx, cy - sy, cx + sx, cy + sy),
                 (cx + sx, cy + sy, cx - sx, cy + sy), (cx - sx, cy + sy, cx - sx, cy - sy)]
    return np.asarray(segs, np.float64)


def _cast(segs: np.ndarray, pose: np.ndarray, n_beams: int = 181) -> np.ndarray:
    """(n_beams,) float32 ranges over [-90°, 90°] from pose (x, y, theta); inf where nothing is hit."""
    ang = pose[2] + np.linspace(-np.pi / 2, np.pi / 2, n_beams)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (b, 2)
    p, q = segs[:, :2], segs[:, 2:] - segs[:, :2]  # (s, 2)
    denom = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]  # (b, s)
    w = p[None, :, :] - pose[None, None, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * q[None, :, 1] - w[..., 1] * q[None, :, 0]) / denom
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    return np.where(hit, t, np.inf).min(axis=1).astype(np.float32)


def _frame(seq: int, segs: np.ndarray, pose: np.ndarray) -> Frame:
    return Frame(seq=seq, stamp_s=float(seq), ranges_m=_cast(segs, np.asarray(pose, float)),
                 angle_min_rad=-np.pi / 2, angle_increment_rad=np.pi / 180, max_range_m=50.0,
                 odom_delta=np.zeros(3))


def _label(seq: int, node: int, travelled_m: float, odom_heading_rad: float = 0.0) -> Label:
    return Label(seq=seq, submap_id=node // 4, node_id=node, submap_shift=False, node_shift=False,
                 shift_reason="", delta_app=0.0, delta_heading_rad=0.0, travelled_m=travelled_m,
                 odom_pose=np.array([0.0, 0.0, odom_heading_rad]))


def _belief(seq: int, node: int = NO_NODE, topk: tuple[int, ...] = (), prob: float = 0.9) -> Belief:
    return Belief(seq=seq, node_id=node, submap_id=max(node, 0) // 4, prob=prob, p_unmapped=0.05,
                  relocalized=node >= 0, topk=tuple(NodeProb(n, prob / (i + 1)) for i, n in enumerate(topk)),
                  confidence=0.5)


def _stored(v: Verifier, items: list[tuple[Frame, int, float]]) -> None:
    """Store frames (frame, node, travelled_m) with unrelocalized beliefs."""
    for f, node, s in items:
        out = v.step(f, _label(f.seq, node, s), _belief(f.seq))
        if v.cfg.global_frames == 0:  # the global search verifies unrelocalized frames too
            assert out.node_id == NO_NODE and out.score == 0.0 and out.confidence == 0.0


POSE_A = np.array([6.0, 7.0, 0.3])


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose of b in a's frame (x, y, theta)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, (b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi])


@pytest.mark.parametrize("offset", [(0.3, -0.2, 0.25), (-0.5, 0.4, -0.45), (0.0, 0.0, 0.0)])
def test_scan_against_itself_shifted_and_rotated_scores_high_and_recovers_the_pose(offset) -> None:
    segs = _world(1)
    pose_b = POSE_A + np.array(offset)
    v = Verifier(VerifyConfig())
    _stored(v, [(_frame(0, segs, POSE_A), 0, 0.0)])
    out = v.step(_frame(1, segs, pose_b), _label(1, 7, 50.0), _belief(1, node=0))
    assert out.node_id == 0 and out.matched_seq == 0 and out.submap_id == 0
    assert out.inlier_ratio > 0.7 and out.rms_m < 0.05  # a 0.45 rad turn leaves ~20 % of the beams unseen
    assert out.score > 10.0 and out.confidence == pytest.approx(0.9 * out.score)  # score x filter prob
    want = _rel(POSE_A, pose_b)  # pose of the current sensor in the stored frame
    np.testing.assert_allclose(out.T_matched_scan[:2], want[:2], atol=0.02)
    assert abs(out.T_matched_scan[2] - want[2]) < 0.01


def test_point_to_plane_converges_where_point_to_point_stops_short() -> None:
    """Thinned scans sample a wall at different points: point-to-point creeps, point-to-plane lands."""
    segs = _world(4)
    pose_b = POSE_A + np.array([0.4, 0.3, -0.2])
    want = _rel(POSE_A, pose_b)
    err = {}
    for icp in ("point", "plane"):
        v = Verifier(VerifyConfig(icp=icp))
        _stored(v, [(_frame(0, segs, POSE_A), 0, 0.0)])
        out = v.step(_frame(1, segs, pose_b), _label(1, 7, 50.0), _belief(1, node=0))
        err[icp] = float(np.hypot(*(out.T_matched_scan[:2] - want[:2])))
        assert out.node_id == 0 and out.inlier_ratio > 0.8
    assert err["plane"] < 0.02 < err["point"]


def test_a_featureless_corridor_is_down_weighted() -> None:
    """Two parallel walls pin nothing along the corridor: the constraint factor takes the score down."""
    corridor = np.array([[0.0, 0.0, 60.0, 0.0], [0.0, 3.0, 60.0, 3.0]])
    pose = np.array([20.0, 1.5, 0.0])
    scores = {}
    for power in (0.0, 0.5):
        v = Verifier(VerifyConfig(constraint_power=power))
        _stored(v, [(_frame(0, corridor, pose), 0, 0.0)])
        out = v.step(_frame(1, corridor, pose + np.array([4.0, 0.1, 0.05])), _label(1, 7, 50.0),
                     _belief(1, node=0))
        assert np.isfinite(out.score) and out.score >= 0.0 and isinstance(out.score, float)
        scores[power] = out.score
    assert scores[0.5] < 0.3 * scores[0.0]


def test_a_different_place_scores_low() -> None:
    v = Verifier(VerifyConfig())
    _stored(v, [(_frame(0, _world(1), POSE_A), 0, 0.0)])
    same = Verifier(VerifyConfig())
    _stored(same, [(_frame(0, _world(2), POSE_A), 0, 0.0)])
    query = _frame(1, _world(2), POSE_A + np.array([0.2, 0.1, 0.1]))
    other = v.step(query, _label(1, 7, 50.0), _belief(1, node=0))
    right = same.step(query, _label(1, 7, 50.0), _belief(1, node=0))
    assert other.node_id == 0  # the claim is checked, not dropped: it just scores low
    assert other.score < 0.35 * right.score
    assert other.inlier_ratio < 0.6 < right.inlier_ratio


def test_unrelocalized_belief_verifies_nothing_without_the_global_search() -> None:
    v = Verifier(VerifyConfig(global_frames=0))
    _stored(v, [(_frame(0, _world(1), POSE_A), 0, 0.0)])
    out = v.step(_frame(1, _world(1), POSE_A), _label(1, 7, 50.0), _belief(1))
    assert (out.node_id, out.matched_seq, out.score, out.confidence) == (NO_NODE, -1, 0.0, 0.0)
    assert len(v.store) == 2  # still stored for later frames


def test_stored_frames_inside_the_exclusion_window_are_not_used() -> None:
    v = Verifier(VerifyConfig(exclusion_m=10.0))
    _stored(v, [(_frame(0, _world(1), POSE_A), 0, 0.0)])
    out = v.step(_frame(1, _world(1), POSE_A), _label(1, 7, 9.0), _belief(1, node=0))
    assert out.node_id == 0 and out.matched_seq == -1 and out.score == 0.0
    out = v.step(_frame(2, _world(1), POSE_A), _label(2, 7, 10.5), _belief(2, node=0))
    assert out.matched_seq == 0 and out.score > 10.0


def test_topk_reranks_to_the_node_that_registers() -> None:
    stored = [(_frame(0, _world(1), POSE_A), 0, 0.0), (_frame(1, _world(3), POSE_A), 1, 5.0)]
    query = _frame(2, _world(1), POSE_A + np.array([0.2, -0.1, 0.1]))
    belief = _belief(2, node=1, topk=(1, 0))  # the filter's MAP node (1) is the wrong place
    by_map = Verifier(VerifyConfig(candidates="map", global_frames=0))
    _stored(by_map, stored)
    by_topk = Verifier(VerifyConfig(candidates="topk", global_frames=0))
    _stored(by_topk, stored)
    a = by_map.step(query, _label(2, 7, 50.0), belief)
    b = by_topk.step(query, _label(2, 7, 50.0), belief)
    assert a.node_id == 1 and a.matched_seq == 1
    assert b.node_id == 0 and b.matched_seq == 0 and b.submap_id == 0 and b.score > 2 * a.score


def test_confidence_combines_with_the_filter_posterior() -> None:
    outs = {}
    for mode in ("score", "score_x_prob", "score_x_conf"):
        v = Verifier(VerifyConfig(confidence=mode, global_frames=0))  # type: ignore[arg-type]
        _stored(v, [(_frame(0, _world(1), POSE_A), 0, 0.0)])
        outs[mode] = v.step(_frame(1, _world(1), POSE_A), _label(1, 7, 50.0), _belief(1, node=0, prob=0.4))
    s = outs["score"].score
    assert outs["score"].confidence == s
    assert outs["score_x_prob"].score == s and outs["score_x_prob"].confidence == pytest.approx(0.4 * s)
    assert outs["score_x_conf"].confidence == pytest.approx(0.5 * s)


def test_bad_seqs_are_rejected_without_changing_state() -> None:
    segs = _world(1)
    good = [(_frame(i, segs, POSE_A + np.array([0.1 * i, 0.0, 0.02 * i])), i // 3, 2.0 * i) for i in range(8)]
    ref, v = Verifier(VerifyConfig()), Verifier(VerifyConfig())
    ref_out = [ref.step(f, _label(f.seq, n, s), _belief(f.seq, node=0 if s > 10 else NO_NODE))
               for f, n, s in good]
    outs = []
    for k, (f, n, s) in enumerate(good):
        outs.append(v.step(f, _label(f.seq, n, s), _belief(f.seq, node=0 if s > 10 else NO_NODE)))
        if k == 4:
            before = len(v.store)
            with pytest.raises(FrameRejected, match="duplicate"):
                v.step(f, _label(f.seq, n, s), _belief(f.seq))
            with pytest.raises(FrameRejected, match="out of order"):
                v.step(good[1][0], _label(1, 0, 2.0), _belief(1))
            nxt = good[5][0]
            with pytest.raises(FrameRejected, match="label seq"):
                v.step(nxt, _label(nxt.seq + 1, 1, 10.0), _belief(nxt.seq))
            with pytest.raises(FrameRejected, match="belief seq"):
                v.step(nxt, _label(nxt.seq, 1, 10.0), _belief(nxt.seq - 1))
            with pytest.raises(FrameRejected, match="node_id"):
                v.step(nxt, _label(nxt.seq, -1, 10.0), _belief(nxt.seq))
            assert len(v.store) == before
    for a, b in zip(ref_out, outs, strict=True):  # the rejected calls left no trace
        assert a.seq == b.seq and a.node_id == b.node_id and a.score == b.score
        np.testing.assert_array_equal(a.T_matched_scan, b.T_matched_scan)


def test_deterministic() -> None:
    frames = loop_frames(n_laps=2, n_beams=91, seed=5, length_m=40, width_m=24)
    a = [o.verification for o in run_batch(frames, PipelineConfig())]
    b = [o.verification for o in run_batch(frames, PipelineConfig())]
    assert sum(x.matched_seq >= 0 for x in a) > 10
    for x, y in zip(a, b, strict=True):
        assert (x.seq, x.node_id, x.matched_seq, x.score, x.confidence) == \
            (y.seq, y.node_id, y.matched_seq, y.score, y.confidence)
        np.testing.assert_array_equal(x.T_matched_scan, y.T_matched_scan)


def test_pipeline_runs_verify_after_the_filter_and_can_switch_it_off() -> None:
    frames = loop_frames(n_laps=2, n_beams=91, seed=3, length_m=40, width_m=24)
    for g in (5, 0):  # default (with the global search) and claim-only
        # this test checks the chain-neighbour mode: no other candidate source (propagation) and the
        # matched frame named (no nearest-frame naming, which may name the node after a neighbour)
        vcfg = {"candidates": "neighbours", "global_frames": g, "propagate_frames": 0, "nearest_chain_m": 0.0}
        mapper = HierMapper(PipelineConfig.model_validate({"verify": vcfg}))
        manual = Verifier(VerifyConfig(**vcfg))
        n_found = 0
        for f in frames:
            o = mapper.step(f)
            want = manual.step(f, o.label, o.belief)
            assert o.verification is not None
            assert (o.verification.node_id, o.verification.matched_seq, o.verification.score) == \
                (want.node_id, want.matched_seq, want.score)
            n_found += int(o.verification.matched_seq >= 0 and not o.belief.relocalized)
            if g:
                continue
            if o.belief.relocalized:  # the MAP node or one of its chain neighbours (candidates="neighbours")
                assert abs(o.verification.node_id - o.belief.node_id) <= 1
            else:
                assert o.verification.node_id == NO_NODE
        assert (n_found > 0) == (g > 0)  # the global search also verifies unrelocalized frames
    off = run_batch(frames[:50], PipelineConfig.model_validate({"verify": {"enabled": False}}))
    assert all(o.verification is None for o in off)


def test_config_is_strict_and_frozen() -> None:
    with pytest.raises(ValidationError):
        VerifyConfig(candidates="all")
    with pytest.raises(ValidationError):
        VerifyConfig(frames_per_node=0)
    with pytest.raises(ValidationError):
        VerifyConfig(nope=1)
    with pytest.raises(ValidationError):
        VerifyConfig().enabled = False  # type: ignore[misc]


def test_store_stays_small() -> None:
    """Stored scans are float32 and thinned: 100k frames stay well under 1 GB."""
    cfg = VerifyConfig()
    v = Verifier(cfg)
    segs = _world(1)
    for i in range(20):
        f = Frame(seq=i, stamp_s=float(i), ranges_m=np.repeat(_cast(segs, POSE_A, 361), 1),
                  angle_min_rad=-np.pi / 2, angle_increment_rad=np.pi / 360, max_range_m=50.0,
                  odom_delta=np.zeros(3))
        v.step(f, _label(i, 0, float(i)), _belief(i))
    pts = [v.store.points_of(i) for i in range(20)]
    assert all(len(p) <= cfg.max_stored_points for p in pts)
    per_frame = cfg.max_stored_points * 2 * 4 + cfg.descriptor_size * 4
    if cfg.freespace_power > 0:  # the polar profile, float16 per bin
        prof = v.store.profile_of(0)
        assert prof is not None and prof.dtype == np.float16 and prof.shape == (cfg.freespace_bins,)
        per_frame += prof.nbytes
    assert per_frame * 100_000 < 0.5e9


def test_verified_confidence_beats_the_filter_on_the_first_intel_frames() -> None:
    """Real data: on the first 300 Intel frames the verified confidence ranks correct node claims
    better (PR-AUC, node level, r = 3 m) than the filter's own confidence."""
    from hiermap.eval.groundtruth import build_ground_truth, gt_poses
    from hiermap.eval.ours import node_matches, node_of_frame, verified_node_matches
    from hiermap.eval.protocol import score_method
    from schemas.recording import read_frames

    frames = list(read_frames(REPO / "recordings" / "intel.mcap"))[:300]
    steps = run_batch(frames, PipelineConfig())
    nodes = node_of_frame([s.label for s in steps], frames)
    gt = build_ground_truth(gt_poses(frames), 3.0, 1.0, 10.0)
    assert gt.n_revisits > 20
    unver = score_method(gt, node_matches([s.belief for s in steps], frames), nodes).curve
    ver = score_method(gt, verified_node_matches([s.verification for s in steps], frames), nodes).curve
    assert ver.pr_auc > unver.pr_auc + 0.05
    assert ver.f1_max > unver.f1_max


def test_bench_verify_command_prints_a_table() -> None:
    from typer.testing import CliRunner

    from services.cli import app

    rec = str(REPO / "recordings" / "intel.mcap")
    res = CliRunner().invoke(app, ["bench", "verify", rec, "--limit", "80"])
    assert res.exit_code == 0, res.output
    assert "Verifier.step per frame" in res.output and "│     80 │" in res.output
    bad = CliRunner().invoke(app, ["bench", "verify", str(REPO / "recordings" / "intel.mcap"),
                                   "--set", "verify.frames_per_node=0"])
    from hiermap.errors import ConfigError  # the CLI's root handler prints it as one line, exit 2

    assert isinstance(bad.exception, ConfigError) and "verify.frames_per_node=0" in str(bad.exception)


def test_neighbours_mode_corrects_a_claim_one_node_off_but_never_jumps_far() -> None:
    stored = [(_frame(0, _world(3), POSE_A), 0, 0.0), (_frame(1, _world(1), POSE_A), 1, 2.0),
              (_frame(2, _world(5), POSE_A), 2, 4.0), (_frame(3, _world(1), POSE_A), 6, 12.0)]
    query = _frame(4, _world(1), POSE_A + np.array([0.2, -0.1, 0.1]))
    v = Verifier(VerifyConfig(candidates="neighbours", global_frames=0))
    _stored(v, stored)
    out = v.step(query, _label(4, 9, 60.0), _belief(4, node=2))  # the filter is one node off
    assert out.node_id == 1 and out.matched_seq == 1
    w = Verifier(VerifyConfig(candidates="neighbours", global_frames=0))
    _stored(w, stored)
    far = w.step(query, _label(4, 9, 60.0), _belief(4, node=4))  # node 6 matches but is not a neighbour
    assert far.node_id == 4 and far.matched_seq == -1 and far.score == 0.0


def test_global_search_recovers_a_revisit_the_filter_misnames() -> None:
    """The filter names node 2 (a different place); node 6 is the revisit, far from the claim in the
    chain: only the global appearance search finds it, and its confidence carries the prior floor."""
    stored = [(_frame(0, _world(3), POSE_A), 0, 0.0), (_frame(1, _world(5), POSE_A), 1, 2.0),
              (_frame(2, _world(7), POSE_A), 2, 4.0), (_frame(3, _world(1), POSE_A), 6, 12.0)]
    query = _frame(4, _world(1), POSE_A + np.array([0.2, -0.1, 0.1]))
    outs = {}
    for g in (0, 3):
        for mode in ("max", "fixed"):
            v = Verifier(VerifyConfig(global_frames=g, global_prior=0.2, global_confidence=mode))
            _stored(v, stored)
            outs[g, mode] = v.step(query, _label(4, 9, 60.0), _belief(4, node=2, prob=0.6))
    off = outs[0, "max"]  # without the global search: the best of the claim's chain neighbours, a wrong place
    assert off.node_id in (1, 2, 3) and off.confidence == pytest.approx(0.6 * off.score)
    for mode in ("max", "fixed"):
        out = outs[3, mode]
        assert out.node_id == 6 and out.matched_seq == 3 and out.submap_id == 1
        assert out.score > 2 * off.score and out.confidence == pytest.approx(0.2 * out.score)
    # also when the filter claims nothing; a node of the filter's top-k keeps its posterior ("max")
    v = Verifier(VerifyConfig(global_frames=3, global_prior=0.2))
    _stored(v, stored)
    lost = v.step(query, _label(4, 9, 60.0), _belief(4))
    assert lost.node_id == 6 and lost.matched_seq == 3 and lost.confidence == pytest.approx(0.2 * lost.score)
    w = Verifier(VerifyConfig(global_frames=3, global_prior=0.2))
    _stored(w, stored)
    ranked = w.step(query, _label(4, 9, 60.0), _belief(4, node=2, topk=(2, 6), prob=0.6))  # 6: p = 0.3
    assert ranked.node_id == 6 and ranked.confidence == pytest.approx(0.3 * ranked.score)


def test_global_descriptor_search_is_the_brute_force_nearest_outside_the_exclusion_window() -> None:
    from hiermap.verify.store import ScanStore

    rng = np.random.default_rng(7)
    cfg = VerifyConfig()
    store = ScanStore(cfg)
    desc = rng.uniform(0, 20, (300, cfg.descriptor_size)).astype(np.float32)
    for i in range(300):
        store.add(i, i // 10, 0.5 * i, desc[i], np.zeros((0, 2)))
    q = rng.uniform(0, 20, cfg.descriptor_size).astype(np.float32)
    d = ((desc[:201] - q) ** 2).sum(axis=1)  # travel <= 100 m: the first 201 frames
    assert store.nearest_global(q, 100.0, 7) == [int(i) for i in np.argsort(d, kind="stable")[:7]]
    assert store.nearest_global(q, -1.0, 7) == []
    assert store.nearest_global(q, 1.0, 7) == [int(i) for i in np.argsort(d[:3], kind="stable")]
    assert store.nearest_global(desc[42], 1e9, 1) == [42]


def test_global_search_timing_runs_on_a_small_store() -> None:
    from hiermap.verify.bench import global_search_ms

    med, p99 = global_search_ms(n_frames=2000, n_queries=5)
    assert 0.0 < med <= p99


# ---- free space, inlier spread, odometric heading ----------------------------------------------------
def _aliased_corridor() -> np.ndarray:
    """A 6 m wide corridor along x (walls y = ±3, end wall at x = 60) with a 0.4 m post on both walls every
    5 m (any stretch registers onto any other 5 m multiple away) and one 3 m doorway at x = 21..24 in
    the left wall onto a room (back wall y = 8): the only thing that tells x = 15 from x = 25 apart."""
    segs = [(-5, -3, 60, -3), (60, -3, 60, 3), (-5, 3, 21, 3), (24, 3, 60, 3),
            (21, 3, 21, 8), (24, 3, 24, 8), (14, 8, 32, 8)]
    for x in range(0, 60, 5):
        segs += [(x, -3, x, -2.6), (x, -2.6, x + 0.4, -2.6), (x + 0.4, -2.6, x + 0.4, -3),
                 (x, 3, x, 2.6), (x, 2.6, x + 0.4, 2.6), (x + 0.4, 2.6, x + 0.4, 3)]
    return np.asarray(segs, np.float64)


def test_free_space_flags_the_aliased_corridor_stretch_not_the_true_match() -> None:
    """The current scan at x = 15 sees through the doorway; registered onto the stretch at x = 25 (same
    posts, identity pose) the stored wall there lies in that seen-through space. The true match (a
    frame 0.3 m back, at its true relative pose) violates nothing."""
    from hiermap.verify.freespace import erode, freespace_factor, freespace_violations, polar_profile
    from hiermap.verify.store import points

    segs = _aliased_corridor()
    cur = _frame(2, segs, np.array([15.0, 0.0, 0.0]))
    true_f = _frame(0, segs, np.array([14.7, 0.0, 0.0]))
    alias_f = _frame(1, segs, np.array([25.0, 0.0, 0.0]))
    cfg = VerifyConfig()
    frames = {"cur": cur, "t": true_f, "a": alias_f}
    er = {k: erode(polar_profile(f, cfg.freespace_bins)) for k, f in frames.items()}
    p = {k: points(f, 180, 40.0) for k, f in frames.items()}
    v_true = freespace_violations(p["cur"], er["cur"], p["t"], er["t"], np.array([0.3, 0.0, 0.0]), 0.5)
    v_alias = freespace_violations(p["cur"], er["cur"], p["a"], er["a"], np.zeros(3), 0.5)
    assert max(v_true) == 0.0
    assert v_alias[1] > 0.03  # stored wall points where the current beams went through the doorway
    assert freespace_factor(*v_alias, 8.0) < 0.8 * freespace_factor(*v_true, 8.0)
    # the same through the Verifier: each stored frame alone, claimed by the filter
    conf = {}
    for name, f in (("true", true_f), ("alias", alias_f)):
        for power in (0.0, 8.0):
            v = Verifier(VerifyConfig(freespace_power=power, global_frames=0, heading_check=False,
                                      spread_power=0.0))
            _stored(v, [(f, 0, 0.0)])
            out = v.step(cur, _label(2, 7, 50.0), _belief(2, node=0))
            assert out.matched_seq == f.seq and out.inlier_ratio > 0.8  # both register well
            conf[name, power] = out.confidence
    assert conf["true", 8.0] == pytest.approx(conf["true", 0.0])
    assert conf["alias", 8.0] < 0.8 * conf["alias", 0.0]
    assert conf["alias", 8.0] < conf["true", 8.0]


def test_free_space_profile_bins_and_unknown_beams() -> None:
    from hiermap.verify.freespace import erode, polar_profile, violation_ratio

    r = np.full(181, 5.0, np.float32)
    r[90] = np.inf  # straight ahead: no return
    f = Frame(seq=0, stamp_s=0.0, ranges_m=r, angle_min_rad=-np.pi / 2, angle_increment_rad=np.pi / 180,
              max_range_m=30.0, odom_delta=np.zeros(3))
    prof = polar_profile(f, 180)
    assert prof.dtype == np.float16 and prof.shape == (180,)
    assert np.count_nonzero(prof) == 91  # 2° bins over the front half; the back half is unknown
    assert np.all(prof[prof > 0] == 5.0)
    far = polar_profile(f, 180, no_return_m=50.0)  # capped at the sensor's max range
    assert far.max() == 5.0  # the bin of the no-return beam also holds a 5 m beam (the minimum wins)
    er = erode(prof)
    inside = np.array([[2.0, 0.1], [1.0, -1.0]] * 6)  # 2 m and 1.4 m ahead: inside the 5 m free space
    behind = np.array([[-2.0, 0.1]] * 12)  # the unknown back half: no evidence
    assert violation_ratio(inside, er, 0.5) == 1.0
    assert violation_ratio(behind, er, 0.5) == 0.0
    assert violation_ratio(inside[:4], er, 0.5) == 0.0  # fewer than min_points known: no evidence
    assert violation_ratio(np.array([[4.8, 0.0]] * 12), er, 0.5) == 0.0  # within the margin of the wall


def test_a_small_matched_structure_is_down_weighted_by_its_spread() -> None:
    """A corner seen from 1 m registers with a tiny RMS; its inlier spread (~1 m) is far below
    spread_ref_m, so the score drops by (spread / ref)^power; a room-sized match keeps its score."""
    from hiermap.verify.register import inlier_geometry, normals

    corner = np.array([[0.0, -1.0, 1.0, -1.0], [1.0, -1.0, 1.0, 1.0]])
    pose = np.array([0.0, 0.0, 0.0])
    scores = {}
    for power in (0.0, 1.5):
        v = Verifier(VerifyConfig(spread_power=power, global_frames=0))
        _stored(v, [(_frame(0, corner, pose), 0, 0.0)])
        out = v.step(_frame(1, corner, pose + np.array([0.05, 0.02, 0.02])), _label(1, 7, 50.0),
                     _belief(1, node=0))
        scores[power] = out.score
    pts = v.store.points_of(0)
    c, spread = inlier_geometry(pts, pts, normals(pts)[0], np.zeros(3), 0.2)
    want = float(np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1))))
    assert spread == pytest.approx(want) and spread < 1.5 and c > 0.5
    assert scores[1.5] == pytest.approx(scores[0.0] * (spread / 3.0) ** 1.5, rel=0.1)
    room = {}
    for power in (0.0, 1.5):
        v = Verifier(VerifyConfig(spread_power=power, global_frames=0))
        _stored(v, [(_frame(0, _world(1), POSE_A), 0, 0.0)])
        room[power] = v.step(_frame(1, _world(1), POSE_A + np.array([0.1, 0.0, 0.0])), _label(1, 7, 50.0),
                             _belief(1, node=0)).score
    assert room[1.5] == pytest.approx(room[0.0])


def test_a_registration_against_the_odometric_heading_is_down_weighted() -> None:
    """Same scan, stored with an odometric heading π away (a corridor seen the opposite way registers with
    a small rotation): factor ~0; 0.5 rad away (within heading_tol_rad): 1; π away after a long
    travel (drift tolerance heading_drift_rad_per_m × travel): 1 again."""
    segs = _world(1)
    out = {}
    for stored_heading, travelled in ((0.0, 50.0), (np.pi, 50.0), (0.5, 50.0), (np.pi, 500.0)):
        for check in (False, True):
            v = Verifier(VerifyConfig(heading_check=check, global_frames=0))
            v.step(_frame(0, segs, POSE_A), _label(0, 0, 0.0, stored_heading), _belief(0))
            out[stored_heading, travelled, check] = v.step(
                _frame(1, segs, POSE_A + np.array([0.1, 0.0, 0.0])), _label(1, 7, travelled, 0.0),
                _belief(1, node=0)).score
    for key in ((0.0, 50.0), (0.5, 50.0), (np.pi, 500.0)):
        assert out[(*key, True)] == pytest.approx(out[(*key, False)]) and out[(*key, False)] > 10
    assert out[np.pi, 50.0, True] < 1e-3 * out[np.pi, 50.0, False]


@pytest.mark.parametrize("turn_rad, drift_rad", [(0.9, 0.15), (-1.3, -0.2), (0.2, 0.0)])
def test_odometry_started_registration_finds_the_match_of_the_full_start_search(turn_rad, drift_rad) -> None:
    """One coarse start at the odometric heading change (init_heading="odom", off by drift_rad) names
    the same stored frame and pose as 12 starts around the circle, among stored frames of other places,
    also for a 1.3 rad turn (which leaves ~30 % of the 180° scan unseen)."""
    segs = _world(2)
    places = [np.array([6.0, 7.0, 0.3]), np.array([18.0, 4.0, 2.0]), np.array([12.0, 10.0, -1.0]),
              np.array([4.0, 3.0, 1.2])]
    pose_b = places[0] + np.array([0.3, -0.2, turn_rad])
    got = {}
    circle = tuple(np.linspace(-np.pi, np.pi, 12, endpoint=False))
    for name, cfg in (("full", VerifyConfig(init_rotations_rad=circle)),
                      ("odom", VerifyConfig(init_heading="odom", init_rotations_rad=(0.0,)))):
        v = Verifier(cfg)
        for i, p in enumerate(places):
            v.step(_frame(i, segs, p), _label(i, i, 20.0 * i, float(p[2])), _belief(i))
        got[name] = v.step(_frame(9, segs, pose_b), _label(9, 9, 200.0, float(pose_b[2]) + drift_rad),
                           _belief(9, node=0))
    want = _rel(places[0], pose_b)
    for out in got.values():
        assert out.matched_seq == 0 and out.node_id == 0 and out.score > 2.0
        np.testing.assert_allclose(out.T_matched_scan[:2], want[:2], atol=0.03)
        assert abs(out.T_matched_scan[2] - want[2]) < 0.01
    np.testing.assert_allclose(got["odom"].T_matched_scan, got["full"].T_matched_scan, atol=0.01)


def test_initial_rotations_centre_on_the_odometric_heading_change() -> None:
    from hiermap.verify.register import initial_rotations
    rel = np.array([0.0, 3.0, -3.1])
    np.testing.assert_allclose(initial_rotations(rel, VerifyConfig()), np.tile([0.0, -0.5, 0.5], (3, 1)))
    got = initial_rotations(rel, VerifyConfig(init_heading="odom_zero", init_rotations_rad=(0.0, 0.5)))
    want = np.array([[0.0, 0.5, 0.0], [3.0, 3.5 - 2 * np.pi, 0.0], [-3.1, -2.6, 0.0]])
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_pruned_coarse_pass_keeps_the_leaders_results_and_the_best_registration() -> None:
    """coarse_prune_iter: runs far behind the best stop early; the runs that go on end exactly where the
    unpruned pass puts them, and the registration picked among 5 places × 3 starts is the same."""
    from hiermap.verify.batch_icp import icp_batch, pad_targets
    from hiermap.verify.register import normals, register_top
    from hiermap.verify.store import points
    segs = _world(3)
    places = [np.array([6.0, 7.0, 0.3]), np.array([18.0, 4.0, 2.0]), np.array([12.0, 10.0, -1.0]),
              np.array([4.0, 3.0, 1.2]), np.array([20.0, 11.0, -2.5])]
    tg = [points(_frame(i, segs, p), 180, 40.0) for i, p in enumerate(places)]
    src = points(_frame(9, segs, places[3] + np.array([0.3, -0.2, 0.35])), 60, 40.0)
    tgt = np.repeat(pad_targets(tg), 3, axis=0)
    nrm = np.repeat(pad_targets([normals(t)[0] for t in tg], 0.0), 3, axis=0)
    pose0 = np.zeros((15, 3))
    pose0[:, 2] = np.tile([0.0, -0.5, 0.5], 5)
    full = icp_batch(src, tgt, pose0, 4, 1.0, 0.2, nrm)
    pruned = icp_batch(src, tgt, pose0, 4, 1.0, 0.2, nrm, prune_after=1, prune_keep=0.7)
    lead = np.flatnonzero(pruned[1] >= 0.7 * pruned[1].max())
    assert 1 <= len(lead) < 15 and int(np.argmax(full[1])) in lead
    np.testing.assert_allclose(pruned[0][lead], full[0][lead], atol=2e-3)
    np.testing.assert_allclose(pruned[1][lead], full[1][lead])
    a = register_top(src, tg, VerifyConfig(coarse_target_points=0))[0]
    b = register_top(src, tg, VerifyConfig(coarse_target_points=0, coarse_prune_iter=1,
                                           coarse_prune_keep=0.7))[0]
    assert a.index == b.index == 3 and a.score > 10
    np.testing.assert_allclose(a.pose, b.pose, atol=1e-3)


def test_starts_the_heading_check_would_reject_are_skipped_without_changing_accepted_matches() -> None:
    """heading_prune_rad: a stored frame whose odometric heading is π away after 50 m of travel gets no
    coarse run at all (it scored ~0 through the heading check anyway); accepted registrations (0.5 rad
    away; π away after 500 m, inside the drift tolerance) are exactly those of the unpruned search."""
    segs = _world(1)
    out = {}
    for stored_heading, travelled in ((0.0, 50.0), (np.pi, 50.0), (0.5, 50.0), (np.pi, 500.0)):
        for prune in (0.0, 0.6):
            v = Verifier(VerifyConfig(heading_prune_rad=prune, global_frames=0))
            v.step(_frame(0, segs, POSE_A), _label(0, 0, 0.0, stored_heading), _belief(0))
            out[stored_heading, travelled, prune] = v.step(
                _frame(1, segs, POSE_A + np.array([0.1, 0.0, 0.0])), _label(1, 7, travelled, 0.0),
                _belief(1, node=0))
    for key in ((0.0, 50.0), (0.5, 50.0), (np.pi, 500.0)):
        a, b = out[(*key, 0.0)], out[(*key, 0.6)]
        assert a.score > 10 and b.score == a.score and b.matched_seq == a.matched_seq == 0
        np.testing.assert_array_equal(a.T_matched_scan, b.T_matched_scan)
    assert out[np.pi, 50.0, 0.0].score < 1e-2 and out[np.pi, 50.0, 0.6].score == 0.0
    assert out[np.pi, 50.0, 0.6].matched_seq < 0


@pytest.mark.parametrize("offset", [(0.3, -0.2, 0.35), (-0.4, 0.3, -0.6)])
def test_coarse_pass_on_thinned_targets_picks_the_match_of_the_full_pass(offset) -> None:
    """coarse_target_points: the coarse iterations align to 90 of the 180 stored points (the ranking and
    the refinement use all of them); among 5 places it names the same stored frame and pose as the
    full pass."""
    from hiermap.verify.register import register_top
    from hiermap.verify.store import points
    segs = _world(3)
    places = [np.array([6.0, 7.0, 0.3]), np.array([18.0, 4.0, 2.0]), np.array([12.0, 10.0, -1.0]),
              np.array([4.0, 3.0, 1.2]), np.array([20.0, 11.0, -2.5])]
    tg = [points(_frame(i, segs, p), 180, 40.0) for i, p in enumerate(places)]
    src = points(_frame(9, segs, places[3] + np.array(offset)), 60, 40.0)
    a = register_top(src, tg, VerifyConfig(coarse_target_points=0))[0]
    b = register_top(src, tg, VerifyConfig(coarse_target_points=90))[0]
    assert a.index == b.index == 3 and a.score > 5
    np.testing.assert_allclose(b.pose, a.pose, atol=2e-3)
    assert b.score == pytest.approx(a.score, rel=0.02)


# ---- nearest stored frame along the odometric chain, box factor, match propagation (issue #3, H-B) --
def test_pose_algebra_round_trips() -> None:
    # the verify stage's pose algebra is hiermap.se2 (scalar ⊕ and the broadcasting ⊖a ⊕ b)
    from hiermap.se2 import compose_one as compose
    from hiermap.se2 import relative
    rng = np.random.default_rng(11)
    for _ in range(20):
        a, p = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
        a[2], p[2] = rng.uniform(-np.pi, np.pi, 2)
        b = compose(a, p)  # p in a's frame, expressed in the parent frame
        want = p - [0, 0, 2 * np.pi * round(p[2] / (2 * np.pi))]
        np.testing.assert_allclose(relative(a, b[None])[0], want, atol=1e-9)
        np.testing.assert_allclose(relative(a, b), relative(a, b[None])[0], atol=1e-9)
        np.testing.assert_allclose(_rel(a, b), relative(a, b[None])[0], atol=1e-9)


def _pass_poses(n: int, step_m: float = 0.5) -> np.ndarray:
    """(n, 3) dead-reckoned poses along a gentle arc, step_m apart."""
    th = np.linspace(0.0, 0.8, n)
    xy = np.cumsum(step_m * np.column_stack([np.cos(th), np.sin(th)]), axis=0)
    return np.column_stack([xy, th])


def test_nearest_in_chain_names_the_frame_the_registration_lands_on() -> None:
    from hiermap.se2 import relative as relative_poses
    from hiermap.verify.nearest import nearest_in_chain
    odom = _pass_poses(30)
    idx = np.arange(30)
    rng = np.random.default_rng(4)
    for j, k in ((4, 10), (20, 14), (7, 7)):
        noise = np.array([*rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.05, 0.05)])
        T = relative_poses(odom[j], odom[k][None])[0] + noise  # the current sensor near frame k, seen from j
        i, T_i, ratio = nearest_in_chain(idx, odom, j, odom[j], T, 3.0, 1.0)
        assert abs(i - k) <= 1  # neighbours 0.5 m apart: the noise may tip it to one of them
        np.testing.assert_allclose(T_i, relative_poses(odom[i], odom[k][None])[0] + 0, atol=0.6)
        assert ratio < 0.25
    # outside every frame's box (5 m to the side): ratio > 1; no window: the matched frame itself
    T_far = np.array([0.0, 5.0, 0.0])
    assert nearest_in_chain(idx, odom, 4, odom[4], T_far, 3.0, 1.0)[2] > 1.0
    i, T_i, ratio = nearest_in_chain(idx[:0], odom[:0], 4, odom[4], T_far, 3.0, 1.0)
    assert i == 4 and np.array_equal(T_i, T_far) and ratio == pytest.approx(5.0 / 3.0)


def _olabel(seq: int, node: int, travelled_m: float, pose: np.ndarray) -> Label:
    """Label with the full dead-reckoned pose (odometry = ground truth here)."""
    return Label(seq=seq, submap_id=node // 4, node_id=node, submap_shift=False, node_shift=False,
                 shift_reason="", delta_app=0.0, delta_heading_rad=0.0, travelled_m=travelled_m,
                 odom_pose=np.asarray(pose, np.float64))


def _straight_pass(v: Verifier, segs: np.ndarray, n: int, per_node: int, x0: float = 4.0, y: float = 7.0,
                   seq0: int = 0, node0: int = 0, travel0: float = 0.0) -> list[np.ndarray]:
    """Store n frames 0.5 m apart along +x (nodes of per_node frames) with unrelocalized beliefs."""
    poses = []
    for k in range(n):
        pose = np.array([x0 + 0.5 * k, y, 0.0])
        poses.append(pose)
        seq = seq0 + k
        v.step(_frame(seq, segs, pose), _olabel(seq, node0 + k // per_node, travel0 + 0.5 * k, pose),
               _belief(seq))
    return poses


def test_the_named_node_is_the_one_nearest_to_the_registered_pose() -> None:
    """The filter claims node 0 (frames 0-5); the current scan is at frame 6's place (node 1), 0.5 m
    ahead of node 0's last frame. Registration to node 0 is right, but its frames are farther than the
    nearest stored frame: with the chain on, node 1 and frame 6 are named, the pose composed into it."""
    segs = _world(1)
    outs = {}
    for chain in (0.0, 6.0):
        v = Verifier(VerifyConfig(global_frames=0, candidates="map", nearest_chain_m=chain,
                                  propagate_frames=0))
        poses = _straight_pass(v, segs, 16, 6)
        q = poses[6] + np.array([0.1, 0.05, 0.05])
        outs[chain] = v.step(_frame(100, segs, q), _olabel(100, 9, 60.0, q), _belief(100, node=0))
    off, on = outs[0.0], outs[6.0]
    assert off.node_id == 0 and off.matched_seq <= 5 and np.hypot(*off.T_matched_scan[:2]) > 0.5
    assert off.score > 3 and off.inlier_ratio > 0.7
    assert on.node_id == 1 and on.matched_seq == 6 and on.score == off.score
    np.testing.assert_allclose(on.T_matched_scan, [0.1, 0.05, 0.05], atol=0.15)


def test_a_registration_outside_the_protocol_box_loses_confidence() -> None:
    """The current scan 1.6 m from the only stored frame: inside a 3 m box the box factor is 1, outside
    a 1 m box it is ~0; the registration and the named frame are the same."""
    segs = _world(1)
    outs = {}
    for radius in (3.0, 1.0):
        v = Verifier(VerifyConfig(global_frames=0, candidates="map", nearest_chain_m=0.0, propagate_frames=0,
                                  nearest_box_decay=0.05, nearest_radius_m=radius))
        v.step(_frame(0, segs, POSE_A), _olabel(0, 0, 0.0, POSE_A), _belief(0))
        q = POSE_A + np.array([1.5, 0.5, 0.1])
        outs[radius] = v.step(_frame(1, segs, q), _olabel(1, 5, 50.0, q), _belief(1, node=0))
    assert outs[3.0].matched_seq == outs[1.0].matched_seq == 0 and outs[3.0].score == outs[1.0].score > 1
    assert outs[3.0].confidence == pytest.approx(0.9 * outs[3.0].score)
    assert outs[1.0].confidence < 1e-6 * outs[3.0].confidence


def test_a_confident_match_propagates_to_the_next_frame_the_filter_misnames() -> None:
    """Frame 100 is verified at node 0 (claim right); at frame 101, 1 m on, the filter claims node 9,
    another place (a different world), and the global search is off: only the propagated candidates
    (the previous registration ∘ odometry) find node 1 / frame 12; without propagation the claim stays."""
    segs, other = _world(1), _world(5)
    outs = {}
    for prop in (0, 2):
        v = Verifier(VerifyConfig(global_frames=0, candidates="map", propagate_frames=prop,
                                  nearest_chain_m=6.0, propagate_min_conf=0.5))
        poses = _straight_pass(v, segs, 16, 6)
        _straight_pass(v, other, 8, 4, seq0=20, node0=9, travel0=10.0)
        q0 = poses[10] + np.array([0.1, 0.0, 0.0])
        first = v.step(_frame(100, segs, q0), _olabel(100, 20, 60.0, q0), _belief(100, node=1))
        assert first.node_id == 1 and first.confidence > 0.5
        q1 = q0 + np.array([1.0, 0.0, 0.0])
        outs[prop] = v.step(_frame(101, segs, q1), _olabel(101, 20, 61.0, q1), _belief(101, node=9))
    assert outs[0].node_id == 9 or outs[0].confidence < 0.5 * outs[2].confidence
    assert outs[2].node_id == 2 and abs(outs[2].matched_seq - 12) <= 1 and outs[2].score > 5


def test_a_predicted_start_reaches_an_offset_the_zero_start_cannot_and_is_refined_on_request() -> None:
    """A scan 2.5 m and 0.3 rad from the stored one: ICP from zero (1 m gate) does not get there, from
    the predicted pose it does; `also_refine` adds the best run of the listed targets to the refined
    ones when the coarse ranking puts another target first."""
    from hiermap.verify.register import register_top
    from hiermap.verify.store import points
    segs, cfg = _world(1), VerifyConfig()
    stored = points(_frame(0, segs, POSE_A), cfg.max_stored_points, cfg.max_point_range_m)
    cur_pose = POSE_A + np.array([2.2, 1.2, 0.3])
    src = points(_frame(1, segs, cur_pose), cfg.max_source_points, cfg.max_point_range_m)
    want = _rel(POSE_A, cur_pose)
    zero = register_top(src, [stored], cfg)[0]
    assert np.hypot(*(zero.pose[:2] - want[:2])) > 0.5
    starts = np.asarray([want[2] + np.asarray(cfg.init_rotations_rad)])
    pred = register_top(src, [stored], cfg, None, 1, starts, np.asarray([want[:2] + [0.2, -0.2]]))[0]
    np.testing.assert_allclose(pred.pose[:2], want[:2], atol=0.05)
    assert pred.score > 5 * max(zero.score, 1e-9)
    same = points(_frame(2, segs, cur_pose + np.array([0.05, 0.0, 0.0])), cfg.max_stored_points,
                  cfg.max_point_range_m)  # target 0 (near-identical scan) ranks first
    two = register_top(src, [same, stored], cfg, None, 1)
    assert [r.index for r in two] == [0]
    both = register_top(src, [same, stored], cfg, None, 1, also_refine=[1])
    assert [r.index for r in both] == [0, 1] and both[0].pose.tolist() == two[0].pose.tolist()


def test_odom_window_is_the_travel_stretch_around_a_frame_outside_the_exclusion() -> None:
    from hiermap.verify.store import ScanStore
    s = ScanStore(VerifyConfig())
    pts = np.column_stack([np.linspace(1, 5, 20), np.linspace(-2, 2, 20)])
    for k in range(100):
        s.add(k, k // 10, 0.5 * k, np.zeros(32, np.float32), pts, None, 0.01 * k, (0.5 * k, 0.0))
    idx, odom = s.odom_window(40, 3.0, 1e9)
    assert idx.tolist() == list(range(34, 47)) and np.allclose(odom[:, 0], 0.5 * idx)
    idx, _ = s.odom_window(40, 3.0, 21.0)  # frames farther than max_travel_m are excluded
    assert idx.tolist() == list(range(34, 43))
    np.testing.assert_allclose(s.odom_of(7), [3.5, 0.0, 0.07])


# ---- multi-scan context check (hiermap.verify.context) --------------------------------------------
def _context_worlds() -> tuple[np.ndarray, np.ndarray]:
    """(stored world, alias world): a seeded 40 x 14 m room with boxes, and the same room with one more
    box at x 15.5-18.5, y 8.3-10 — behind a sensor at x = 20 on the line y = 7 looking +x (a 180°
    scan from there cannot see it), in view of the frames 1-6 m before it."""
    rng = np.random.default_rng(11)
    w, h = 40.0, 14.0
    segs = [(0, 0, w, 0), (w, 0, w, h), (w, h, 0, h), (0, h, 0, 0)]
    for _ in range(14):
        cx, cy = rng.uniform(2, w - 2), rng.choice([rng.uniform(1.5, 4.5), rng.uniform(10.0, 12.5)])
        sx, sy = rng.uniform(0.3, 1.2, 2)
        segs += [(cx - sx, cy - sy, cx + sx, cy - sy), (cx + sx, cy - sy, cx + sx, cy + sy),
                 (cx + sx, cy + sy, cx - sx, cy + sy), (cx - sx, cy + sy, cx - sx, cy - sy)]
    stored = np.asarray(segs, np.float64)
    box = [(15.5, 8.3, 18.5, 8.3), (18.5, 8.3, 18.5, 10.0), (18.5, 10.0, 15.5, 10.0), (15.5, 10.0, 15.5, 8.3)]
    return stored, np.concatenate([stored, np.asarray(box, np.float64)])


def _context_claim(world: np.ndarray, cfg: VerifyConfig) -> object:
    """Stored pass along y = 7 (x 4 → 30, 0.5 m apart, 6 frames a node) in the stored world, then a second
    pass (travel 60 m on) in `world` from x 14 to x 20; the frame at x 20 claims the node of the stored
    frame there (12 m of the first pass: node 5)."""
    stored, _ = _context_worlds()
    v = Verifier(cfg)
    _straight_pass(v, stored, 53, 6)
    for k, x in enumerate(np.arange(14.0, 20.0, 0.5)):
        pose = np.array([x, 7.0, 0.0])
        v.step(_frame(200 + k, world, pose), _olabel(200 + k, 30, 60.0 + 0.5 * k, pose), _belief(200 + k))
    q = np.array([20.0, 7.0, 0.0])
    return v.step(_frame(300, world, q), _olabel(300, 30, 63.0, q), _belief(300, node=5))


def test_a_context_alias_that_a_single_scan_cannot_reject_is_rejected() -> None:
    """The claim at x = 20 sees the same scan in both worlds (identical single-scan registration and
    confidence with the context check off); in the alias world the frames before it saw a box where
    the stored pass's beams went through, so the context check cuts that claim's confidence and leaves
    the true one's."""
    stored, alias = _context_worlds()
    q = np.array([20.0, 7.0, 0.0])
    assert np.array_equal(_frame(0, stored, q).ranges_m, _frame(0, alias, q).ranges_m)  # one scan: no tell
    base = dict(global_frames=0, candidates="map", propagate_frames=0)
    out = {(w, on): _context_claim(world, VerifyConfig(**base, context_check=on))
           for w, world in (("true", stored), ("alias", alias)) for on in (False, True)}
    assert out["true", False].confidence == out["alias", False].confidence > 0.5  # the single scan can't tell
    assert out["true", True].confidence > 0.9 * out["true", False].confidence
    assert out["alias", True].confidence < 0.5 * out["alias", False].confidence
    assert out["alias", True].node_id == out["alias", False].node_id  # the check lowers, never renames


def test_context_check_measures_the_violation_and_needs_a_context() -> None:
    """context_check on the alias claim: violation ratio > 0 and factor (1 − v)^power; with a context of
    the matched frame alone (a store of one frame) there is no evidence: factor 1."""
    from hiermap.se2 import relative as relative_poses
    from hiermap.verify.context import chain_pose, context_check
    from hiermap.verify.store import points

    stored, alias = _context_worlds()
    cfg = VerifyConfig(global_frames=0, candidates="map", propagate_frames=0, context_check=True)
    v = Verifier(cfg)
    poses = _straight_pass(v, stored, 53, 6)
    for k, x in enumerate(np.arange(14.0, 20.0, 0.5)):
        pose = np.array([x, 7.0, 0.0])
        v.step(_frame(200 + k, alias, pose), _olabel(200 + k, 30, 60.0 + 0.5 * k, pose), _belief(200 + k))
    q = np.array([20.0, 7.0, 0.0])
    cur = points(_frame(300, alias, q), cfg.max_stored_points, cfg.max_point_range_m)
    chain = chain_pose(v.store, cur, q, cfg)
    np.testing.assert_allclose(chain[2], 0.0, atol=0.02)  # the scan-matched chain follows the true path
    j = 32  # the stored frame at x = 20
    T = relative_poses(poses[j], q[None])[0]
    f, viol, _ = context_check(v.store, j, T, cur, chain, 63.0, 53.0, cfg)
    assert viol > 0.03 and f == pytest.approx((1 - viol) ** cfg.context_power)
    one = Verifier(cfg)
    one.step(_frame(0, stored, poses[j]), _olabel(0, 0, 0.0, poses[j]), _belief(0))
    assert context_check(one.store, 0, T, cur, q, 63.0, 53.0, cfg)[0] == 1.0


def test_chain_step_corrects_a_drifted_odometric_step_and_falls_back_when_unsure() -> None:
    """Two scans 0.5 m apart: the odometric step off by 0.2 m and 0.08 rad is scan-matched back to the
    true one; too few points: the odometric step is kept."""
    from hiermap.se2 import relative as relative_poses
    from hiermap.verify.context import chain_step
    from hiermap.verify.register import normals
    from hiermap.verify.store import points

    segs = _world(1)
    a, b = POSE_A, POSE_A + np.array([0.45, 0.2, 0.05])
    pa, pb = points(_frame(0, segs, a), 180, 40.0), points(_frame(1, segs, b), 180, 40.0)
    true = relative_poses(a, b[None])[0]
    odo = true + np.array([0.2, -0.1, 0.08])
    got = chain_step(pa, normals(pa)[0], pb, odo, VerifyConfig())
    np.testing.assert_allclose(got, true, atol=0.03)
    assert np.array_equal(chain_step(pa, normals(pa)[0], pb[:5], odo, VerifyConfig()), odo)


def test_pick_applies_the_context_factor_but_offers_the_drift_model_the_confidence_without_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """pick: the context factor (here a fixed 0.25) lowers the winner's score and confidence and can
    change the winner; the confidence the drift model is offered stays the one without it (with the
    context factor in it, ACES fell to 0.028 / 0.177 R@100%P / F1max: docs/method-impl.md §5 step 9)."""
    import hiermap.verify.pick as pk
    from hiermap.verify.factors import Query
    from hiermap.verify.register import Registration
    from hiermap.verify.store import ScanStore

    calls: list[int] = []

    def fake_context(store, j, T, pts, chain, travel_m, max_travel_m, cfg):  # noqa: ANN001, ANN202
        calls.append(int(j))
        return (0.25 if j == 0 else 1.0), 0.0, 0.0

    monkeypatch.setattr(pk, "context_check", fake_context)
    regs = [Registration(0, np.zeros(3), 0.9, 0.02, 10.0), Registration(1, np.zeros(3), 0.9, 0.02, 6.0)]
    owner = [(0, 0.8), (1, 0.8)]
    out = {}
    for on in (False, True):
        cfg = VerifyConfig(context_check=on, freespace_power=0, heading_check=False, drift_tracking=False)
        q = Query(cfg, ScanStore(cfg), np.zeros(3), 50.0, 40.0, None, np.zeros(3))
        out[on] = pk.pick(q, regs, [0, 1], owner, np.zeros((0, 2)), _belief(0, node=0))
    best_off, conf_off, plain_off = out[False]
    best_on, conf_on, plain_on = out[True]
    assert best_off.index == 0 and conf_off == pytest.approx(8.0) and plain_off == pytest.approx(8.0)
    assert best_on.index == 1 and conf_on == pytest.approx(4.8) and best_on.score == pytest.approx(6.0)
    assert plain_on == pytest.approx(4.8)  # the winner's confidence before any context factor
    assert calls == [0, 1]  # lazily: best first, then the one that can still win
    regs2 = [regs[0], Registration(1, np.zeros(3), 0.9, 0.02, 1.0)]  # the penalised one still wins
    best, conf, plain = pk.pick(q, regs2, [0, 1], owner, np.zeros((0, 2)), _belief(0, node=0))
    assert best.index == 0 and conf == pytest.approx(2.0) and plain == pytest.approx(8.0)
