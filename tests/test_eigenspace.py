"""Eigenspace (thesis §3.4): rebuild from running sums equals PCA from scratch; submap Gaussians."""

from __future__ import annotations

import numpy as np
import pytest

from hiermap.eigenspace import Eigenspace, EigenspaceConfig
from hiermap.segmentation import FrameRejected, Segmenter
from hiermap.types import Frame, Label

D = 97


def make_stream(n: int, seed: int, submap_len: int = 13) -> tuple[list[Frame], list[Label]]:
    rng = np.random.default_rng(seed)
    frames, labels = [], []
    base = rng.uniform(1, 10, D)
    for i in range(n):
        if i % submap_len == 0:
            base = rng.uniform(1, 10, D)
        z = base + 0.3 * rng.standard_normal(D)
        frames.append(Frame(i, 0.1 * i, z.astype(np.float32), -np.pi / 2, np.pi / (D - 1), 30.0, np.zeros(3)))
        sub = i // submap_len
        labels.append(Label(i, sub, sub, i % submap_len == 0, i % submap_len == 0, "", 0.0, 0.0, float(i),
                            np.zeros(3)))
    return frames, labels


def test_rebuild_from_sums_equals_pca_from_scratch() -> None:
    frames, labels = make_stream(200, seed=0)
    es = Eigenspace(EigenspaceConfig(n_components=12, clip_range_m=None, feature="ranges"))
    models = []
    for f, lb in zip(frames, labels, strict=True):
        eig, model = es.step(f, lb)
        if model is not None:
            models.append((f.seq, model))
    assert len(models) == 200 // 13
    seq, m = models[-1]
    assert m.seq == seq  # delivered with the first frame projected in it, the one after the shift
    X = np.array([f.ranges_m for f in frames[:seq - 1]], dtype=np.float64)  # frames before the shift
    psi = X.mean(0)
    C = (X - psi).T @ (X - psi) / len(X)
    evals, evecs = np.linalg.eigh(C)
    top = evecs[:, ::-1][:, :12]
    np.testing.assert_allclose(m.mean, psi, atol=1e-9)
    np.testing.assert_allclose(m.eigenvalues, evals[::-1][:12], rtol=1e-8)
    np.testing.assert_allclose(np.abs(np.sum(top * m.basis, axis=0)), 1.0, atol=1e-7)  # same up to sign
    np.testing.assert_allclose(m.basis.T @ m.basis, np.eye(12), atol=1e-10)
    # submap Gaussians (eq 3.20, 3.21) by direct projection of the stored frames
    subs = np.array([lb.submap_id for lb in labels[:seq - 1]])
    for row, sid in enumerate(m.submap_ids):
        W = (X[subs == sid] - m.mean) @ m.basis
        wbar = W.mean(0)
        sigma = np.sum((W - wbar) ** 2) / (len(W) - 1)
        np.testing.assert_allclose(m.submap_means[row], wbar, atol=1e-8)
        assert m.submap_spreads[row] == pytest.approx(sigma, rel=1e-4)
        assert m.submap_counts[row] == len(W)


def test_eigenframe_uses_current_basis_and_model_only_at_shifts() -> None:
    frames, labels = make_stream(60, seed=1)
    es = Eigenspace(EigenspaceConfig(n_components=8, feature="ranges", clip_range_m=None))
    model = None
    prev = None
    for f, lb in zip(frames, labels, strict=True):
        eig, new = es.step(f, lb)
        # the label that starts a submap (after the first) rebuilds; the next frame gets the model
        assert (new is not None) == (prev is not None and prev.submap_shift and prev.seq > 0)
        prev = lb
        model = new or model
        if model is None:
            assert eig.model_version == 0 and np.all(eig.w == 0)
        else:
            assert eig.model_version == model.version
            expect = model.basis.T @ (f.ranges_m.astype(float) - model.mean)
            np.testing.assert_allclose(eig.w, expect, atol=1e-9)


def test_fewer_beams_than_lambda_pads() -> None:
    frames, labels = make_stream(40, seed=2)
    es = Eigenspace(EigenspaceConfig(n_components=200))
    out = [es.step(f, lb) for f, lb in zip(frames, labels, strict=True)]
    m = [mm for _, mm in out if mm is not None][-1]
    assert m.basis.shape == (D, 200) and out[-1][0].w.shape == (200,)


def test_rejects_mismatched_or_repeated_input_without_state_change() -> None:
    frames, labels = make_stream(30, seed=3)
    es = Eigenspace()
    for f, lb in zip(frames[:20], labels[:20], strict=True):
        es.step(f, lb)
    n = es.n_frames
    with pytest.raises(FrameRejected):
        es.step(frames[19], labels[19])  # duplicate
    with pytest.raises(FrameRejected):
        es.step(frames[21], labels[20])  # label for another frame
    bad = Frame(20, 2.0, np.ones(D + 1, np.float32), -1.5, 0.01, 30.0, np.zeros(3))
    with pytest.raises(FrameRejected):
        es.step(bad, labels[20])  # beam count change
    assert es.n_frames == n
    es.step(frames[20], labels[20])
    assert es.n_frames == n + 1


def test_with_real_segmenter_labels() -> None:
    frames, _ = make_stream(80, seed=4)
    seg, es = Segmenter(), Eigenspace()
    versions = [es.step(f, seg.step(f))[0].model_version for f in frames]
    assert versions == sorted(versions)


def test_node_means_and_exemplars_equal_direct_projection() -> None:
    frames, labels = make_stream(120, seed=5)
    cfg = EigenspaceConfig(n_components=10, feature="ranges", clip_range_m=None, exemplar_spacing_m=3.0)
    es = Eigenspace(cfg)
    m = None
    for f, lb in zip(frames, labels, strict=True):
        m = es.step(f, lb)[1] or m
    X = np.array([f.ranges_m for f in frames], dtype=np.float64)
    nodes = np.array([lb.node_id for lb in labels])
    for row, nid in enumerate(m.node_ids):
        direct = (X[nodes == nid].mean(0) - m.mean) @ m.basis
        np.testing.assert_allclose(m.node_means[row], direct, atol=1e-8)
    assert np.all(np.diff(m.exemplar_nodes) >= 0)
    # exemplars: the first frame of each node, then one per 3 m of travel (labels travel 1 m a frame)
    expect = [i for i in range(m.seq - 1) if i % 13 == 0 or (i % 13) % 3 == 0]
    np.testing.assert_array_equal(m.exemplar_nodes[: len(expect)], nodes[expect])
    np.testing.assert_allclose(m.exemplar_w[: len(expect)], (X[expect] - m.mean) @ m.basis, atol=1e-3)


def test_buffers_grow_past_their_capacity_without_changing_values() -> None:
    """100 submaps/nodes and 200 exemplars: the scatter (8 rows), node-mean and exemplar (64 rows)
    buffers double several times; every Gaussian and projection still equals the direct one."""
    frames, labels = make_stream(400, seed=6, submap_len=4)
    cfg = EigenspaceConfig(n_components=8, feature="ranges", clip_range_m=None, exemplar_spacing_m=2.0)
    es = Eigenspace(cfg)
    m = None
    for f, lb in zip(frames, labels, strict=True):
        m = es.step(f, lb)[1] or m
    X = np.array([f.ranges_m for f in frames], dtype=np.float64)
    nodes = np.array([lb.node_id for lb in labels])
    assert len(m.submap_ids) == 99 and len(m.exemplar_nodes) >= 190
    for row, nid in enumerate(m.node_ids):
        W = (X[nodes == nid] - m.mean) @ m.basis
        np.testing.assert_allclose(m.node_means[row], W.mean(0), atol=1e-8)
        assert m.submap_spreads[row] == pytest.approx(np.sum((W - W.mean(0)) ** 2) / (len(W) - 1), rel=1e-4)
    ex = [i for i in range(m.seq - 1) if i % 4 in (0, 2)]  # node starts, then every 2 m
    np.testing.assert_array_equal(m.exemplar_nodes, nodes[ex])
    np.testing.assert_allclose(m.exemplar_w, (X[ex] - m.mean) @ m.basis, atol=1e-3)


@pytest.mark.parametrize("d", [60, 320])  # the divide-and-conquer branch and the subset branch
def test_top_eigh_is_the_leading_eigenpairs_on_both_branches(d: int) -> None:
    from hiermap.eigen_linalg import EVD_MAX_DIM, top_eigh

    assert (d <= EVD_MAX_DIM) == (d == 60)
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    spectrum = np.geomspace(100.0, 1e-3, d)  # distinct eigenvalues: the eigenvectors are defined
    C = (Q * spectrum) @ Q.T
    lam = 12
    w, U = top_eigh(np.asfortranarray(np.tril(C)), lam)  # only the lower triangle is read
    assert w.shape == (lam,) and U.shape == (d, lam)
    np.testing.assert_allclose(w, spectrum[:lam][::-1], rtol=1e-10)
    top = Q[:, :lam][:, ::-1]
    np.testing.assert_allclose(np.abs(np.sum(U * top, axis=0)), 1.0, atol=1e-9)  # same vectors up to sign
    w2, U2 = top_eigh(np.asfortranarray(np.tril(C)), lam)
    assert np.array_equal(w, w2) and np.array_equal(U, U2)  # deterministic


def test_sym_packing_gives_the_frobenius_product_and_leading_basis_pads_and_orders() -> None:
    """`SymPacking`: packed(S2 − f·m mᵀ) · weights(P) = ⟨M, P⟩_F for a scatter whose lower triangle is
    garbage (only the upper one is read), as the spreads of eq 3.21 need; `leading_basis`: descending,
    non-negative eigenvalues, and zero directions when λ > d."""
    from hiermap.eigen_linalg import SymPacking, leading_basis

    rng = np.random.default_rng(11)
    d, f = 7, 5
    X = rng.standard_normal((f, d))
    m = X.mean(0)
    S2 = np.asfortranarray(np.triu(X.T @ X) + np.tril(rng.standard_normal((d, d)), -1))
    A = rng.standard_normal((d, d))
    P = A + A.T
    pk = SymPacking(d)
    assert pk.size == d * (d + 1) // 2
    M = X.T @ X - f * np.outer(m, m)
    assert pk.pack_centred(S2, f, m) @ pk.frobenius_weights(P) == pytest.approx(np.sum(M * P), rel=1e-12)
    C = np.asfortranarray(np.cov(X.T))
    evals, U = leading_basis(C.copy(order="F"), 10)
    assert evals.shape == (10,) and U.shape == (d, 10)
    assert np.all(np.diff(evals) <= 0) and np.all(evals >= 0) and not U[:, d:].any() and not evals[d:].any()
    np.testing.assert_allclose(C @ U[:, :d], U[:, :d] * evals[:d], atol=1e-10)


def test_project_changes_nothing_and_absorb_delivers_the_rebuild_with_the_next_frame() -> None:
    """`project` then `absorb` is `step`; `project` alone (repeated, or never followed by `absorb`)
    leaves no trace, even with the stateful viewpoint aligner; the model rebuilt at a submap shift
    comes with the next frame, stamped with that frame's seq, exactly once."""
    from hiermap.alignment import AlignmentConfig

    frames, labels = make_stream(60, seed=8)
    cfg = EigenspaceConfig(n_components=8, feature="ranges", clip_range_m=None)
    for align in (False, True):
        ref, es = (Eigenspace(cfg, AlignmentConfig(enabled=align)) for _ in range(2))
        delivered = 0
        for i, (f, lb) in enumerate(zip(frames, labels, strict=True)):
            e_ref, m_ref = ref.step(f, lb)
            if i % 5 == 3:  # a frame projected but never absorbed (its seq skipped downstream)
                ghost = Frame(f.seq, f.stamp_s, f.ranges_m[::-1].copy(), f.angle_min_rad,
                              f.angle_increment_rad, f.max_range_m, f.odom_delta)
                es.project(ghost)
            e1, m1 = es.project(f)
            e2, m2 = es.project(f)  # again: same answer
            np.testing.assert_array_equal(e1.w, e_ref.w)
            np.testing.assert_array_equal(e2.w, e_ref.w)
            assert e1.model_version == e_ref.model_version
            assert (m1 is None) == (m_ref is None) == (m2 is None)
            if m1 is not None:
                delivered += 1
                assert m1.seq == f.seq == m_ref.seq and m1.version == e1.model_version
                np.testing.assert_array_equal(m1.basis, m_ref.basis)
            es.absorb(f, lb)
        assert delivered == 60 // 13 and es.n_frames == ref.n_frames == 60
