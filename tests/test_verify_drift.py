"""Heading-drift tracking between passes (hiermap.verify.drift, hiermap.verify.passes): seeded
synthetic invariants of the drift estimator, its robustness to aliases, the 2π-branch hypotheses,
the drift-corrected dead reckoning, and the verifier's switch."""

from __future__ import annotations

import numpy as np
import pytest

from hiermap.se2 import compose_one, relative, wrap_angle
from hiermap.verify import Verifier, VerifyConfig
from hiermap.verify.drift import HeadingDrift
from hiermap.verify.drift_branches import DriftHypotheses
from hiermap.verify.passes import CorrectedOdometry
from hiermap.verify.store import ScanStore


def _meas(E, s_now: float, s_then: float, rng: np.random.Generator, noise: float = 0.03) -> float:
    """A match's measurement wrap(Δθ_odom − θ_T) of the true drift function E (callable of travel)."""
    return float(wrap_angle(E(s_now) - E(s_then) + rng.normal(0.0, noise)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_linear_drift_learnt_from_short_loops_predicts_an_unmeasured_long_span(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rate = rng.uniform(-0.06, 0.06)  # rad/m, Intel's is -0.057

    def E(s: float) -> float:
        return rate * s

    hd = HeadingDrift()
    _, std0 = hd.predict(200.0, np.array([100.0]))
    for k in range(12):  # matches 12-16 m apart along the first 100 m
        s_then = 5.0 + 8.0 * k
        s_now = s_then + rng.uniform(12.0, 16.0)
        assert hd.add(s_now, s_then, _meas(E, s_now, s_then, rng))
    mean, std = hd.predict(200.0, np.array([100.0]))  # never measured, 100 m
    assert std[0] < 0.5 * std0[0]
    assert abs(float(wrap_angle(mean[0] - 100.0 * rate))) < max(0.3, 3 * std[0])
    assert np.allclose(hd.drift_at(np.array([0.0, 50.0])), [0.0, 50.0 * rate], atol=0.15)


def test_the_prediction_tightens_with_matches_and_is_deterministic() -> None:
    def run() -> list[float]:
        rng = np.random.default_rng(7)
        hd = HeadingDrift()
        stds = []
        for k in range(8):
            s_now = 30.0 + 2.0 * k
            hd.add(s_now, s_now - 14.0, _meas(lambda s: 0.01 * s, s_now, s_now - 14.0, rng))
            stds.append(float(hd.predict(60.0, np.array([40.0]))[1][0]))
        return stds

    a, b = run(), run()
    assert a == b
    assert all(y <= x + 1e-12 for x, y in zip(a[:-1], a[1:], strict=True))


@pytest.mark.parametrize("offset", [np.pi / 2, -np.pi / 2, np.pi])
def test_an_alias_seen_at_90_or_180_degrees_is_refused_once_the_drift_is_known(offset: float) -> None:
    rng = np.random.default_rng(3)

    def E(s: float) -> float:
        return 0.004 * s

    hd = HeadingDrift()
    for k in range(10):
        s_now = 20.0 + 3.0 * k
        assert hd.add(s_now, s_now - 12.0, _meas(E, s_now, s_now - 12.0, rng))
    n = hd.n_measurements
    assert not hd.add(60.0, 40.0, float(wrap_angle(E(60.0) - E(40.0) + offset)))
    assert hd.n_measurements == n
    assert hd.add(61.0, 41.0, _meas(E, 61.0, 41.0, rng))  # a consistent one still goes in


def test_an_ambiguous_first_loop_is_refused_by_one_model() -> None:
    hd = HeadingDrift()  # prior only: a 73 m span is ambiguous mod 2π
    assert float(hd.predict(73.0, np.array([0.0]))[1][0]) > hd.max_std_rad
    assert not hd.add(73.0, 0.0, 2.0)
    assert hd.n_measurements == 0


def test_branch_hypotheses_resolve_intels_first_loop_with_a_later_short_loop() -> None:
    """Intel-like: drift −0.058 rad/m; the first loop (73 m) measures −4.28 ≡ +2.00 mod 2π; a later
    loop 14 m long (−0.81 rad, unambiguous) picks the right branch, which then predicts a third span."""
    rate = -0.058
    dh = DriftHypotheses()
    for k in range(6):  # a run along the first loop
        assert dh.add(73.5 + k, 0.1 + k, float(wrap_angle(rate * 73.4)))
    assert dh.split and len(dh.hyps) >= 3
    for k in range(6):
        dh.add(100.0 + k, 86.0 + k, float(wrap_angle(rate * 14.0)))
    mean, std = dh.predict(160.0, np.array([110.0]))
    assert float(std[0]) < 1.0
    assert abs(float(wrap_angle(mean[0] - rate * 50.0))) < 0.5
    assert abs(float(dh.drift_at(np.array([73.4]))[0] - rate * 73.4)) < 0.5  # the branch, not mod 2π


def test_an_alias_that_splits_the_model_loses_to_the_model_without_it() -> None:
    """The split match is a corridor seen the opposite way (+π): the later consistent matches refute
    every branch hypothesis, and the model without that match takes over."""
    rate = 0.002
    dh = DriftHypotheses()
    dh.add(150.0, 0.0, float(wrap_angle(rate * 150.0 + np.pi)))  # ambiguous span, an alias
    assert dh.split
    for k in range(30):  # short loops along the same stretch refute it
        s = 12.0 + 5.0 * k
        dh.add(s, s - 12.0, float(wrap_angle(rate * 12.0)))
    mean, std = dh.predict(155.0, np.array([5.0]))
    assert float(std[0]) < 1.0
    assert abs(float(wrap_angle(mean[0] - rate * 150.0))) < 0.5


def _path(seed: int, n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    P = [np.zeros(3)]
    for _ in range(n):
        P.append(compose_one(P[-1], np.array([0.5, rng.normal(0, 0.02), rng.normal(0, 0.08)])))
    P = np.asarray(P)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(P[:, :2], axis=0).T))])
    return P, s


def _stored(odo: np.ndarray, s: np.ndarray, n_frames: int, drift: HeadingDrift | None) -> CorrectedOdometry:
    """The corrected odometry of the first n_frames of the dead-reckoned poses odo (travel s), stored in
    a ScanStore (no points: only the poses and travels matter here) as the verifier stores them."""
    store = ScanStore(VerifyConfig())
    co = CorrectedOdometry(store)
    for k in range(n_frames):
        store.add(k, 0, float(s[k]), np.zeros(store.cfg.descriptor_size, np.float32), np.zeros((0, 2)),
                  None, float(odo[k, 2]), (float(odo[k, 0]), float(odo[k, 1])))
        co.append(drift)
    return co


def test_corrected_odometry_without_drift_is_the_raw_relative_pose() -> None:
    P, s = _path(0)
    co = _stored(P, s, 250, None)
    assert len(co) == 250
    with pytest.raises(IndexError, match="ScanStore first"):  # one owner: the frame must be stored first
        co.append(None)
    assert np.allclose(co.relative_pose(10, P[250], s[250], None), relative(P[10], P[250]), atol=1e-9)


def _biased_and_corrected(P: np.ndarray, s: np.ndarray, rate: float, n_meas: int, n_frames: int):
    """Odometry = the true path P with a heading bias of `rate` rad/m; a drift model told that bias by
    `n_meas` measurements over 12 m spans every 10 m; the corrected odometry of the first `n_frames`."""
    odo = [P[0].copy()]
    for k in range(1, len(P)):
        d = relative(P[k - 1], P[k])
        d[2] += rate * (s[k] - s[k - 1])
        odo.append(compose_one(odo[-1], d))
    odo = np.asarray(odo)
    hd = HeadingDrift()
    for k in range(n_meas):
        hd.add_unwrapped(10.0 * k + 12.0, 10.0 * k, rate * 12.0)
    co = _stored(odo, s, n_frames, hd)
    co.refresh(hd)
    return odo, hd, co


def test_corrected_odometry_removes_a_known_heading_bias() -> None:
    """Odometry = the true path with a heading bias of 0.05 rad/m; the drift model told that bias
    (measurements of it) recovers the true relative pose of two frames 100 m apart."""
    P, s = _path(1, 400)
    odo, hd, co = _biased_and_corrected(P, s, 0.05, n_meas=20, n_frames=300)
    j = int(np.searchsorted(s, s[300] - 100.0))
    raw = relative(odo[j], odo[300])
    fixed = co.relative_pose(j, odo[300], s[300], hd)
    truth = relative(P[j], P[300])
    assert np.hypot(*(fixed[:2] - truth[:2])) < 1.0 < np.hypot(*(raw[:2] - truth[:2]))
    assert abs(float(wrap_angle(fixed[2] - truth[2]))) < 0.1


@pytest.mark.parametrize("seed", [2, 3])
def test_nearest_naming_on_the_corrected_stretch_removes_the_stretchs_heading_drift(seed: int) -> None:
    """Odometry with a heading bias of 0.09 rad/m (Intel's local rate): composing a registration into
    a neighbour 4 m along the stored stretch with the raw dead-reckoned poses turns it by ~0.36 rad;
    with the drift-corrected poses (`CorrectedOdometry.corrected_of`, `nearest_drift_corrected`) the
    composed heading is the true one to 0.05 rad."""
    from hiermap.verify.nearest import nearest_in_chain
    P, s = _path(seed, 200)
    odo, hd, co = _biased_and_corrected(P, s, 0.09, n_meas=12, n_frames=len(P))
    j = 100
    far = int(np.searchsorted(s, s[j] + 4.0))
    w = np.arange(j - 12, far + 1)
    cur = compose_one(P[far], np.array([0.3, 0.2, 0.1]))  # the true current pose, near frame `far`
    T_j = relative(P[j], cur)  # a perfect registration onto frame j
    for poses, ok in ((odo[w], False), (co.corrected_of(w), True)):
        i2, pose, _ = nearest_in_chain(w, poses, j, poses[w == j][0], T_j, 3.0, 0.9)
        assert i2 >= far - 3  # a frame near the current pose, 3-4 m along the stretch from j
        err = abs(float(wrap_angle(pose[2] - relative(P[i2], cur)[2])))
        assert (err < 0.05) if ok else (err > 0.25)


def test_the_switch_turns_the_drift_model_off() -> None:
    assert Verifier(VerifyConfig(drift_tracking=False)).drift is None
    v = Verifier(VerifyConfig())
    assert v.drift is not None and v.drift.n_measurements == 0


def test_bad_drift_parameters_are_rejected() -> None:
    with pytest.raises(ValueError):
        HeadingDrift(knot_m=0.0)
    with pytest.raises(ValueError):  # pydantic ValidationError is a ValueError
        VerifyConfig(drift_knot_m=-1.0)
