"""The heading-drift smoother's sparse solver (hiermap.verify.drift_info) against the dense reference on
seeded synthetic problems with long-range loop measurements, a long run, and `bench verify --drift`."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from hiermap.se2 import wrap_angle
from hiermap.verify.drift import HeadingDrift
from hiermap.verify.drift_bench import drift_costs, synthetic_loops
from hiermap.verify.drift_branches import DriftHypotheses


def _pair(seed: int, n_meas: int = 200) -> tuple[HeadingDrift, HeadingDrift, float]:
    """The same random problem (loops to uniformly random earlier travel) in both solvers."""
    rng = np.random.default_rng(seed)
    sparse, dense = HeadingDrift(solver="sparse"), HeadingDrift(solver="dense")
    s = 0.0
    for _ in range(n_meas):
        s += rng.uniform(0.5, 8.0)
        s_then, m = rng.uniform(0.0, max(0.0, s - 12.0)), rng.normal(0.0, 1.0)
        for hd in (sparse, dense):
            hd.add_unwrapped(s, s_then, m)
    return sparse, dense, s


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sparse_solver_equals_the_dense_reference(seed: int) -> None:
    sparse, dense, s = _pair(seed)
    assert sparse._info.n == dense._info.n > 100
    assert np.array_equal(sparse._info.matrix().toarray(), dense._info.matrix())  # same H, bit for bit
    assert len(sparse._info._far) > 100  # long-range entries, not just the band
    q = np.random.default_rng(seed + 10).uniform(0.0, s + 30.0, 40)  # some beyond the last knot
    (ms, ss), (md, sd) = sparse.predict(s, q), dense.predict(s, q)
    assert np.allclose(ms, md, rtol=0, atol=1e-9) and np.allclose(ss, sd, rtol=0, atol=1e-9)
    assert ss.min() > 1e-3 and np.abs(ms).max() > 0.1  # not a trivial answer
    assert np.allclose(sparse.drift_at(q), dense.drift_at(q), rtol=0, atol=1e-9)
    H = dense._info.matrix()  # an independent check of the variance: c·H⁻¹·c with a plain solve
    idx, val = dense._coeffs(s, q[:5])
    C = np.zeros((5, H.shape[0]))
    np.add.at(C, (np.arange(5)[:, None], idx), val)
    var = np.einsum("ij,ji->i", C, np.linalg.solve(H, C.T))
    assert np.allclose(np.sqrt(var), ss[:5], rtol=1e-7, atol=1e-9)


def test_cached_covariance_columns_follow_every_change_of_the_model() -> None:
    """Predictions interleaved with measurements and new knots (each invalidates the cache), one
    query many times (cache hits) and a deep copy (DriftHypotheses splits) stay equal to the dense."""
    rng = np.random.default_rng(5)
    sparse, dense = HeadingDrift(solver="sparse"), HeadingDrift(solver="dense")
    s = 0.0
    for k in range(60):
        s += rng.uniform(1.0, 6.0)
        q = np.concatenate([rng.uniform(0.0, s, 3), [s - 20.0]])
        for _ in range(2):
            (ms, ss), (md, sd) = sparse.predict(s, q), dense.predict(s, q)
            assert np.allclose(ms, md, rtol=0, atol=1e-9) and np.allclose(ss, sd, rtol=0, atol=1e-9)
        if k % 3:
            m = rng.normal(0.0, 0.5)
            sparse.add_unwrapped(s, float(q[0]), m)
            dense.add_unwrapped(s, float(q[0]), m)
    twin = copy.deepcopy(sparse)
    assert np.array_equal(twin.predict(s, q)[1], sparse.predict(s, q)[1])
    twin.add_unwrapped(s, 3.0, 1.0)  # the copy is independent of the original
    assert not np.allclose(twin.predict(s, np.array([3.0]))[1], sparse.predict(s, np.array([3.0]))[1])
    assert np.allclose(sparse.predict(s, q)[1], dense.predict(s, q)[1], rtol=0, atol=1e-9)


def test_hypotheses_over_the_sparse_solver_equal_those_over_the_dense() -> None:
    """The gated path (add: predict, unwrap, gate) with the branch split of DriftHypotheses."""
    rate = -0.058
    a, b = DriftHypotheses(solver="sparse"), DriftHypotheses(solver="dense")
    q = np.array([5.0, 50.0, 110.0])
    for dh in (a, b):
        for k in range(6):
            dh.add(73.5 + k, 0.1 + k, float(wrap_angle(rate * 73.4)))
    assert a.split and len(a.hyps) == len(b.hyps) >= 3 and a.scores == b.scores
    for _ in range(2):  # after the split (several hypotheses), then after a short loop picked one
        (ma, sa), (mb, sb) = a.predict(160.0, q), b.predict(160.0, q)
        assert np.allclose(ma, mb, rtol=0, atol=1e-9) and np.allclose(sa, sb, rtol=0, atol=1e-9)
        for dh in (a, b):
            for k in range(6):
                dh.add(100.0 + k, 86.0 + k, float(wrap_angle(rate * 14.0)))
        assert a.scores == b.scores


def test_a_20_km_run_with_loops_every_50_to_200_m_learns_the_drift() -> None:
    loops = synthetic_loops(20_000.0, seed=4, burst=2)
    assert len(loops) > 150 and np.all(loops[:, 1] < loops[:, 0])
    hd = HeadingDrift()
    for s_now, s_then, m in loops:
        hd.add_unwrapped(s_now, s_then, m)
    assert hd._n > 2000 and hd._info.factor_nnz == 0  # nothing solved yet
    pick = loops[np.random.default_rng(0).choice(len(loops), 30, replace=False)]
    mean, std = np.empty(30), np.empty(30)
    for k, (s_now, s_then, _) in enumerate(pick):
        mean[k], std[k] = (v[0] for v in hd.predict(s_now, np.array([s_then])))
    assert np.all(np.abs(mean - pick[:, 2]) <= 4.0 * std + 1e-6)  # the truth within the predicted std
    assert np.median(std) < 0.1  # a measured pair is known to about one measurement's std
    assert hd._info.factor_nnz < 20 * hd._info.n  # the factor stays sparse (linear in the knots)


def test_synthetic_loops_are_seeded_and_validated() -> None:
    a, b = synthetic_loops(3000.0, seed=1), synthetic_loops(3000.0, seed=1)
    assert np.array_equal(a, b) and not np.array_equal(a, synthetic_loops(3000.0, seed=2))
    r = synthetic_loops(3000.0, seed=1, world="random")
    assert len(r) and np.all(r[:, 1] <= r[:, 0] - 20.0 + 1e-9)
    with pytest.raises(ValueError, match="world"):
        synthetic_loops(1000.0, world="maze")
    with pytest.raises(ValueError, match="solver"):
        HeadingDrift(solver="qr")
    cost = drift_costs(synthetic_loops(2000.0, seed=0), "sparse", n_updates=3, n_predicts=3)
    assert cost.update_ms > 0 and cost.predict_ms > 0 and cost.nnz_factor >= cost.nnz_info // 2 > 0


def test_bench_verify_drift_prints_the_table() -> None:
    from typer.testing import CliRunner

    from hiermap.errors import InputError
    from services.cli import app

    res = CliRunner().invoke(app, ["bench", "verify", "--drift", "--drift-km", "1", "--drift-km", "2",
                                   "--drift-dense-max-km", "1"])
    assert res.exit_code == 0, res.output
    assert "HeadingDrift cost against travel" in res.output and "GB" in res.output  # dense skipped at 2 km
    assert res.output.count("sparse") == 2 and res.output.count("dense") == 2
    for args, what in ((["bench", "verify"], "--drift"), (["bench", "verify", "--drift", "--drift-world",
                                                           "maze"], "maze")):
        bad = CliRunner().invoke(app, args)
        assert isinstance(bad.exception, InputError) and what in str(bad.exception)
