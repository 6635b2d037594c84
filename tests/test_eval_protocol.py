"""Evaluation protocol (method.md §7) on tiny hand-built trajectories: revisits with the heading
condition and the exclusion window, TP/FP at node and frame level, PR metrics vs brute force."""

from __future__ import annotations

import numpy as np
import pytest

from hiermap.errors import InputError
from hiermap.eval.groundtruth import build_ground_truth, gt_poses, n_candidates, travelled_m
from hiermap.eval.protocol import Matches, correct_mask, frames_to_nodes, localization_error, score_method
from hiermap.eval.scoring import pr_curve
from hiermap.types import Frame


def line(x0: float, x1: float, y: float, heading: float, step: float = 1.0) -> np.ndarray:
    xs = np.arange(x0, x1 + (step if x1 > x0 else -step) / 2, step if x1 > x0 else -step)
    return np.column_stack([xs, np.full_like(xs, y), np.full_like(xs, heading)])


def test_travelled_and_candidates_prefix() -> None:
    s = travelled_m(np.array([[0, 0], [3, 4], [3, 4], [6, 8]], float))
    assert s.tolist() == [0.0, 5.0, 5.0, 10.0]
    # candidates of t: travelled back strictly more than the window
    assert n_candidates(s, 5.0).tolist() == [0, 0, 0, 1]
    assert n_candidates(s, 4.9).tolist() == [0, 1, 1, 3]


def test_opposite_direction_pass_is_not_a_revisit() -> None:
    # out along y=0 heading east for 30 m, back along y=0.5 heading west: same places, opposite view
    poses = np.vstack([line(0, 30, 0.0, 0.0), line(30, 0, 0.5, np.pi)])
    gt = build_ground_truth(poses, radius_m=3.0)
    assert gt.n_revisits == 0
    # with a lax heading tolerance the return pass counts (except near the turn: exclusion window)
    lax = build_ground_truth(poses, radius_m=3.0, heading_tol_rad=np.pi)
    assert lax.n_revisits > 20


def test_same_direction_second_lap_and_exclusion_window() -> None:
    # square loop with 10 m sides driven twice (1 m steps): the second lap revisits the first
    up = np.column_stack([np.full(10, 10.0), np.arange(0, 10.0), np.full(10, np.pi / 2)])
    down = np.column_stack([np.zeros(10), np.arange(10, 0, -1.0), np.full(10, -np.pi / 2)])
    sq = np.vstack([line(0, 9, 0, 0.0), up, line(10, 1, 10, np.pi), down])
    poses = np.vstack([sq, sq])
    gt = build_ground_truth(poses, radius_m=0.5, exclusion_m=10.0)
    n = len(sq)
    assert not gt.revisit[:n].any()  # the first 40 m never come back within 0.5 m and 1 rad
    assert gt.revisit[n:].all()
    t = n + 5
    assert np.flatnonzero(gt.near[t]).tolist() == [5]
    # exclusion larger than one lap: nothing is a candidate
    assert build_ground_truth(poses, 0.5, exclusion_m=100.0).n_revisits == 0
    # the near set only holds candidates (frames > exclusion back), never the recent past
    wide = build_ground_truth(poses, radius_m=3.0, exclusion_m=10.0)
    for t in range(len(poses)):
        js = np.flatnonzero(wide.near[t])
        assert np.all(wide.travelled[t] - wide.travelled[js] > 10.0)


def test_tp_fp_logic_frame_and_node_level() -> None:
    sq = np.vstack([line(0, 39, 0, 0.0)])
    poses = np.vstack([sq, sq])  # a teleport back to the start: frames 40.. revisit 0..
    gt = build_ground_truth(poses, radius_m=1.5, exclusion_m=10.0)
    nodes = np.arange(80) // 10
    target = np.full(80, -1)
    target[45] = 5        # exact: TP
    target[46] = 30       # wrong place on a revisit frame: FP
    target[10] = 0        # claim on a non-revisit frame: FP
    target[47] = 2        # node level: frame 2 is in node 0, which does not hold frame 7 (within 1.5 m)
    m = Matches(target.astype(np.int64), np.linspace(1, 0, 80), "frame")
    ok = correct_mask(gt, m, nodes)
    assert ok[45] and not ok[46] and not ok[10] and not ok[47]
    node_m = frames_to_nodes(m, nodes)
    assert node_m.target[47] == 0
    ok_n = correct_mask(gt, node_m, nodes)
    assert ok_n[45] and not ok_n[46] and not ok_n[10]
    assert ok_n[47]  # node 0 holds frames 0..9, among them frame 7 (within 1.5 m of frame 47's pose)
    # a node-level claim of an unknown node is simply wrong
    assert not correct_mask(gt, Matches(np.full(80, 99, np.int64), np.zeros(80), "node"), nodes).any()
    sc = score_method(gt, m, nodes)
    assert sc.curve.n_revisits == 40
    assert sc.curve.tp[-1] == 1 and sc.curve.fp[-1] == 3


def brute_force(score, has, correct, n_rev):  # noqa: ANN001, ANN201
    pts = []
    for tau in sorted(set(score[has].tolist()), reverse=True):
        claim = has & (score >= tau)
        tp = int((claim & correct).sum())
        fp = int((claim & ~correct).sum())
        pts.append((tp / (tp + fp), tp / n_rev, tp, fp))
    r100 = max([r for p, r, tp, fp in pts if fp == 0], default=0.0)
    f1 = max([2 * p * r / (p + r) if p + r else 0.0 for p, r, _, _ in pts], default=0.0)
    ap, prev = 0.0, 0.0
    for p, r, _, _ in pts:
        ap += (r - prev) * p
        prev = r
    return r100, f1, ap


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_pr_metrics_match_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 300
    score = np.round(rng.random(n), 2)  # ties on purpose
    has = rng.random(n) < 0.8
    revisit = rng.random(n) < 0.5
    correct = revisit & (rng.random(n) < 0.4 + 0.5 * score)
    n_rev = int(revisit.sum())
    curve = pr_curve(score, has, correct, n_rev)
    r100, f1, ap = brute_force(score, has, correct & has, n_rev)
    assert curve.recall_at_100p == pytest.approx(r100)
    assert curve.f1_max == pytest.approx(f1)
    assert curve.pr_auc == pytest.approx(ap)
    assert np.all(np.diff(curve.recall) >= 0)


def test_recall_at_100p_zero_when_top_claim_wrong_and_perfect_method() -> None:
    correct = np.array([False, True, True, True])
    c = pr_curve(np.array([0.9, 0.8, 0.7, 0.6]), np.ones(4, bool), correct, 3)
    assert c.recall_at_100p == 0.0
    perfect = pr_curve(np.array([0.9, 0.8, 0.7]), np.ones(3, bool), np.ones(3, bool), 3)
    assert perfect.recall_at_100p == 1.0 and perfect.f1_max == 1.0 and perfect.pr_auc == pytest.approx(1.0)
    none = pr_curve(np.zeros(3), np.zeros(3, bool), np.zeros(3, bool), 3)
    assert none.f1_max == 0.0 and none.pr_auc == 0.0 and none.recall_at_100p == 0.0


def test_localization_error_in_nodes_and_metres() -> None:
    poses = np.vstack([line(0, 39, 0, 0.0), line(0, 39, 0, 0.0)])
    gt = build_ground_truth(poses, radius_m=1.0, exclusion_m=10.0)
    nodes = np.arange(80) // 10
    target = np.full(80, -1, np.int64)
    target[55] = 2  # true node of frame 55 is node 1 (frames 10..19, frame 15 at the same place)
    err = localization_error(gt, Matches(target, np.ones(80), "node"), nodes)
    assert err.n_named == 1
    assert err.median_nodes == 1.0
    assert err.median_m == pytest.approx(5.0)  # nearest frame of node 2 is frame 20 at x=20, query x=15


def test_bad_inputs_raise_input_errors() -> None:
    f = Frame(0, 0.0, np.ones(4, np.float32), 0.0, 0.1, 10.0, np.zeros(3), None)
    with pytest.raises(InputError, match="gt_pose"):
        gt_poses([f])
    with pytest.raises(InputError, match="radius_m"):
        build_ground_truth(np.zeros((3, 3)), radius_m=0.0)
    with pytest.raises(InputError, match="level"):
        Matches(np.zeros(2, np.int64), np.zeros(2), "submap")
