"""Topological Bayes filter (thesis §3.5): banded motion = dense, normalisation, loop detection, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from hiermap.bayes import BayesConfig, TopologicalFilter
from hiermap.bayes.motion import banded_node_prediction, submap_shift_prediction
from hiermap.benchmarks.synthetic import loop_frames
from hiermap.observation import NearestExemplar, background_loglik, nearest_exemplar_loglik, submap_loglik
from hiermap.pipeline import run_batch
from hiermap.segmentation import FrameRejected
from hiermap.types import EigenFrame, EigenModel, Label


def dense_prediction(p: np.ndarray, c: np.ndarray, end_m: float, delta: float, sigma: float) -> np.ndarray:
    """Reference: full (n+1)x(n+1) transition matrix, no band (the O(N²) version)."""
    n = len(p)
    T = np.zeros((n + 1, n + 1))  # [nodes..., T0] x sources
    for j in range(n):
        target = c[j] + delta
        beyond = 1.0 - ndtr((end_m - target) / sigma)
        w = np.exp(-0.5 * ((c - target) / sigma) ** 2)
        T[:n, j] = (1 - beyond) * w / w.sum()
        T[n, j] = beyond
    q = T @ np.append(p, 0.0)
    return q


@pytest.mark.parametrize("delta", [0.0, 4.0, 10.0, 27.0])
def test_banded_transition_equals_dense(delta: float) -> None:
    rng = np.random.default_rng(0)
    c = np.cumsum(rng.uniform(3, 10, 12))
    p = rng.random(12)
    p /= p.sum()
    got, left = banded_node_prediction(p, c, c[-1] + 3.0, delta, 3.0, band_sigmas=50.0)
    ref = dense_prediction(p, c, c[-1] + 3.0, delta, 3.0)
    np.testing.assert_allclose(got, ref[:-1], atol=1e-12)
    assert left == pytest.approx(ref[-1], abs=1e-12)
    assert got.sum() + left == pytest.approx(1.0)
    # the default band (3σ) changes the result by less than the tail mass it drops
    got3, left3 = banded_node_prediction(p, c, c[-1] + 3.0, delta, 3.0)
    assert np.max(np.abs(got3 - got)) < 0.03 and got3.sum() + left3 == pytest.approx(1.0)


def test_banded_cost_is_local() -> None:
    n = 20000
    c = np.arange(n) * 10.0 + 5.0
    p = np.zeros(n)
    p[[10, 5000, 19990]] = [0.2, 0.5, 0.3]
    got, left = banded_node_prediction(p, c, n * 10.0, 10.0, 3.0)
    assert got[11] > 0.9 * 0.2 and got[5001] > 0.9 * 0.5
    assert np.count_nonzero(got) <= 9 and got.sum() + left == pytest.approx(1.0)


def test_submap_shift_prediction_gamma() -> None:
    p = np.array([0.5, 0.3, 0.2])
    first_next = np.array([2, 2, -1])  # nodes 0,1 in submap A, node 2 in the last mapped submap
    out, left = submap_shift_prediction(p, first_next, 0.8)
    np.testing.assert_allclose(out, [0.1, 0.06, 0.04 + 0.8 * 0.8])
    assert left == pytest.approx(0.16)


def test_observation_models() -> None:
    w = np.zeros(4)
    means = np.array([[0.0, 0, 0, 0], [1.0, 0, 0, 0], [0.0, 0, 0, 0]])
    spreads = np.array([4.0, 4.0, 40.0])
    g = submap_loglik(w, means, spreads, "gaussian", 1e-6)
    assert g[0] > g[1] and g[0] > g[2]  # normalised: a broad submap does not win by being broad
    v = 1.0
    assert g[0] == pytest.approx(-0.5 * 4 * np.log(2 * np.pi * v))
    t = submap_loglik(w + 1.0, means, spreads, "thesis", 1e-6)
    assert t[2] > t[0]  # eq 3.23 as printed favours broad submaps (the erratum)
    assert t[0] == pytest.approx(-0.5 * 4.0 / 16.0)
    assert background_loglik(w, np.ones(4), "gaussian", 1e-6, 0.0) == pytest.approx(-2 * np.log(2 * np.pi))


@pytest.mark.parametrize("kind", ["gaussian", "thesis"])
def test_nearest_exemplar_kernel_equals_reference_and_brute_force(kind: str) -> None:
    """The per-model kernel gives bit for bit the reference's values, which are the brute-force best
    exemplar's Gaussian; nodes without exemplars get −inf; uneven exemplar counts per node."""
    rng = np.random.default_rng(3)
    lam, n_nodes = 6, 30
    counts = rng.integers(0, 5, n_nodes)  # 0 = a node without exemplars
    nodes = np.repeat(np.arange(n_nodes), counts)
    W = rng.normal(size=(nodes.size, lam))
    spreads = rng.uniform(0.5, 30.0, n_nodes)
    kern = NearestExemplar(W, nodes)
    E = W.astype(np.float32)
    e2 = np.einsum("ij,ij->i", E, E)
    for n in (1, 7, 19, n_nodes):
        kern.prepare(n, spreads, lam, kind, 1e-3)
        for _ in range(3):
            w = rng.normal(size=lam)
            got = kern.loglik(w)
            ref = nearest_exemplar_loglik(w, E, e2, nodes, n, spreads, kind, 1e-3)
            assert np.array_equal(got, ref)
            for i in range(n):
                rows = np.flatnonzero(nodes == i)
                if rows.size == 0:
                    assert got[i] == -np.inf
                    continue
                best = max(submap_loglik(w, W[r][None], spreads[i: i + 1], kind, 1e-3)[0] for r in rows)
                assert got[i] == pytest.approx(best, rel=1e-4, abs=1e-3)


def _label(seq: int, node: int, sub: int, tr: float, ns: bool, ss: bool) -> Label:
    return Label(seq, sub, node, ss, ns, "", 0.0, 0.0, tr, np.zeros(3))


def test_belief_normalized_every_frame_and_valid() -> None:
    outs = run_batch(loop_frames(n_laps=2, n_beams=91, seed=5, length_m=40, width_m=24))
    for o in outs:
        b = o.belief
        mass = b.p_unmapped + sum(x.prob for x in b.topk)
        assert 0.0 <= b.p_unmapped <= 1.0 and mass <= 1.0 + 1e-9
        assert 0.0 <= b.confidence <= 1.0 + 1e-9
        assert b.hypothesis in ("none", "open", "confirmed", "rejected")
        if b.relocalized:
            assert b.node_id == b.topk[0].node_id and b.node_id < o.label.node_id
    tf = TopologicalFilter()
    for o in outs:
        tf.step(o.label, o.eigenframe, o.model)
    assert np.exp(tf._logp).sum() == pytest.approx(1.0, abs=1e-9)


def test_loop_detected_on_synthetic_revisit() -> None:
    """Three laps of the seeded ring world: laps 2-3 revisit lap 1 in the same direction."""
    frames = loop_frames(n_laps=3, n_beams=181, seed=0)
    outs = run_batch(frames)
    n = len(frames)
    lap = n // 3
    node = np.array([o.label.node_id for o in outs])
    xy = np.array([f.gt_pose[:2] for f in frames])

    def correct(t: int, nid: int) -> bool:
        m = np.flatnonzero(node == nid)
        return len(m) > 0 and float(np.min(np.hypot(*(xy[m] - xy[t]).T))) <= 3.0

    later = range(lap + 15, n)
    hits = [outs[t].belief.relocalized and correct(t, outs[t].belief.node_id) for t in later]
    assert np.mean(hits) > 0.5  # chance: about 1 of 18 nodes
    confirmed = [e for o in outs for e in o.loop_events if e.kind == "confirmed" and e.seq > lap]
    assert any(correct(e.seq, e.matched_node) for e in confirmed)
    claims = [t for t in range(n) if outs[t].belief.relocalized and outs[t].belief.confidence >= 0.9]
    assert len(claims) > 20
    assert np.mean([t > lap and correct(t, outs[t].belief.node_id) for t in claims]) > 0.8


def test_filter_rejects_bad_input_without_state_change() -> None:
    tf = TopologicalFilter(BayesConfig())
    w = np.zeros(40)
    tf.step(_label(0, 0, 0, 0.0, True, True), EigenFrame(0, 0, w), None)
    tf.step(_label(1, 0, 0, 1.0, False, False), EigenFrame(1, 0, w), None)
    for lab, eig in [(_label(1, 0, 0, 1.0, False, False), EigenFrame(1, 0, w)),  # duplicate
                     (_label(2, 0, 0, 2.0, False, False), EigenFrame(3, 0, w)),  # seq mismatch
                     (_label(2, 5, 0, 2.0, True, False), EigenFrame(2, 0, w))]:  # node id jump
        with pytest.raises(FrameRejected):
            tf.step(lab, eig, None)
    bad_model = EigenModel(1, 2, np.zeros(8), np.zeros((8, 3)), np.array([0]), np.zeros((1, 3)), np.ones(1),
                           np.array([5]))
    with pytest.raises(FrameRejected):
        tf.step(_label(2, 0, 0, 2.0, False, False), EigenFrame(2, 0, w), bad_model)  # λ mismatch
    b, _ = tf.step(_label(2, 0, 0, 2.0, False, False), EigenFrame(2, 0, w), None)
    assert b.seq == 2 and b.p_unmapped == pytest.approx(1.0)


def test_filter_map_costs_runs_on_a_small_map() -> None:
    """The map-size bench (`hiermap.benchmarks.core.filter_map_costs`) drives the filter to a model of
    n nodes with 5 exemplars each and times the steps after it."""
    from hiermap.benchmarks.core import filter_map_costs

    rows = filter_map_costs((20, 40), n_measure=30)
    assert [(n, k) for n, k, _ in rows] == [(20, 100), (40, 200)]
    assert all(c.n == 30 and 0.0 < c.median_ms <= c.p99_ms for _, _, c in rows)


def test_rank_nodes_orders_by_posterior_breaks_ties_by_node_id_and_sums_the_chain_mass() -> None:
    from hiermap.bayes.ranking import rank_nodes

    p = np.array([0.1, 0.2, 0.3, 0.3, 0.1])  # T^0, nodes 0..3; nodes 1 and 2 tie
    best, topk, mass = rank_nodes(p, top_k=3)
    assert best == 1 and [t.node_id for t in topk] == [1, 2, 0]
    assert mass == pytest.approx(0.2 + 0.3 + 0.3)  # nodes 0, 1, 2
    best, topk, mass = rank_nodes(np.array([0.5, 0.5]), top_k=5)  # one node: k clipped to n
    assert (best, len(topk), mass) == (0, 1, 0.5)


# ---- T^0 on a never-seen place (the "recent" saturation defect and its fix) ------------------------
LAM = 40  # as the default λ: the calibrated T^0 gives a perfect match a margin of τ·λ/(2κ) = 80 nats


def _synthetic_stream(n_m: int, appearance_at: dict[int, np.ndarray], rng: np.random.Generator
                      ) -> list[tuple[Label, EigenFrame, EigenModel | None]]:
    """1 frame per metre, 10 m nodes, 20 m submaps; node i looks like A[i] (its 3 exemplars), frames of
    node i are A[i] + noise unless `appearance_at[t]` says otherwise. A model (submaps so far, v = 1)
    arrives at each submap shift."""
    n_nodes = n_m // 10 + 1
    A = 20.0 * rng.standard_normal((n_nodes, LAM))  # node appearances, far apart
    out = []
    version = 0
    for t in range(n_m):
        node, sub = t // 10, t // 20
        lab = Label(t, sub, node, t % 20 == 0, t % 10 == 0, "", 0.0, 0.0, float(t), np.zeros(3))
        model = None
        if t % 20 == 0 and sub > 0:
            version += 1
            nodes = np.arange(2 * sub)
            ex_nodes = np.repeat(nodes, 3)
            ex_w = A[ex_nodes] + 0.1 * rng.standard_normal((ex_nodes.size, LAM))
            means = A[nodes].reshape(sub, 2, LAM).mean(axis=1)
            model = EigenModel(version, t, np.zeros(8), np.zeros((8, LAM)), np.arange(sub), means,
                               np.full(sub, float(LAM)), np.full(sub, 20), exemplar_nodes=ex_nodes,
                               exemplar_w=ex_w)
        w = appearance_at.get(t, A[node] + 0.1 * rng.standard_normal(LAM))
        out.append((lab, EigenFrame(t, version, w), model))
    return out


def _never_seen_place(model_kind: str) -> tuple[float, float]:
    """Max posterior of a mapped node over 10 m of a never-seen place at t = 45..54 (2–3 nodes admitted),
    and of the correct node over a true revisit of node 0 at t = 65..74."""
    rng = np.random.default_rng(7)
    base = _synthetic_stream(80, {}, np.random.default_rng(7))
    A0 = base[0][1].w  # node 0's look
    new = {}
    for t in range(45, 55):  # d² = 144 from node 0's exemplars (τ·σ = 80), farther from everything else
        u = rng.standard_normal(LAM)
        new[t] = A0 + 12.0 * u / np.linalg.norm(u)
    revisit = {t: A0 + 0.1 * rng.standard_normal(LAM) for t in range(65, 75)}
    tf = TopologicalFilter(BayesConfig(unmapped_model=model_kind))
    p_new, p_rev = 0.0, 0.0
    for lab, eig, model in _synthetic_stream(80, {**new, **revisit}, np.random.default_rng(7)):
        b, _ = tf.step(lab, eig, model)
        if 45 <= lab.seq < 55:
            p_new = max(p_new, 1.0 - b.p_unmapped)
        if 70 <= lab.seq < 75:
            p_rev = max(p_rev, sum(x.prob for x in b.topk if x.node_id == 0))
    return p_new, p_rev


@pytest.mark.parametrize("kind", ["mixture", "calibrated"])
def test_a_never_seen_place_keeps_its_mass_in_t0_with_few_nodes(kind: str) -> None:
    """With T^0 ≥ the calibrated constant, a place at d² = 144 > τ·σ = 80 (default τ 2) from the nearest
    of 2–3 admitted nodes cannot take the posterior from T^0, and a true revisit still does."""
    p_new, p_rev = _never_seen_place(kind)
    assert p_new < 0.05
    assert p_rev > 0.9


def test_recent_t0_saturates_on_a_never_seen_place_the_defect() -> None:
    """The "recent" T^0 (last modelled submap, 20+ m behind) scores the new place worse than node 0
    does, so the nearest old node wins the posterior (the defect the calibrated T^0 fixes)."""
    p_new, _ = _never_seen_place("recent")
    assert p_new > 0.99


def test_robust_floor_bounds_every_log_ratio_and_keeps_the_order() -> None:
    from hiermap.bayes.unmapped import robust_floor

    rng = np.random.default_rng(11)
    ll_nodes = rng.uniform(-400.0, 0.0, 50)
    ll0, nodes = robust_floor(-250.0, ll_nodes, 15.0)
    both = np.append(nodes, ll0)
    # one frame moves no log-ratio by more than the cap (the soft lift adds log(1 + e^−C) at the top)
    assert both.max() - both.min() <= 15.0 + np.log1p(np.exp(-15.0)) + 1e-9
    assert np.all(np.diff(nodes[np.argsort(ll_nodes)]) >= 0)  # monotone (ties at the floor)
    assert np.all(nodes >= ll_nodes)
