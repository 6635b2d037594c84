"""Consistency check of the heading-drift hypothesis (hiermap.verify.drift_monitor): seeded synthetic
streams of drift measurements. A model locked onto a wrong drift by a few early wrong matches is
re-fitted once consistent correct matches accumulate against it (the unmonitored model stays wrong:
the same stream is the fragility the check fixes); a correct model with a few aliases raises no alarm
and answers bit for bit as without the check; the check is deterministic; the verifier wires it."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from hiermap.se2 import wrap_angle
from hiermap.verify import Verifier, VerifyConfig
from hiermap.verify.drift_branches import DriftHypotheses
from hiermap.verify.drift_monitor import MonitoredDrift, PositionJudge

RATE = 0.005  # rad/m, the true drift E(s) = RATE · s


def _meas(s_now: float, s_then: float, rng: np.random.Generator, bias: float = 0.0) -> float:
    return float(wrap_angle(RATE * (s_now - s_then) + bias + rng.normal(0.0, 0.03)))


def _locked_stream(seed: int) -> list[tuple[float, float, float]]:
    """Three early wrong matches (15 m loops, 0.6 rad off: accepted while the model is vague), then
    30 correct ones 60 m apart (which the locked model predicts ~2.4 rad off, with a small std)."""
    rng = np.random.default_rng(seed)
    out = [(s_then + 15.0, s_then, _meas(s_then + 15.0, s_then, rng, bias=0.6)) for s_then in (5.0, 7.0, 9.0)]
    for k in range(30):
        s_now = 100.0 + 2.0 * k
        out.append((s_now, s_now - 60.0, _meas(s_now, s_now - 60.0, rng)))
    return out


def _truth_error(model: DriftHypotheses, s_now: float = 150.0, s_then: float = 90.0) -> float:
    mean, _ = model.predict(s_now, np.array([s_then]))
    return abs(float(wrap_angle(mean[0] - RATE * (s_now - s_then))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_model_locked_by_early_wrong_matches_is_refitted_to_the_truth(seed: int) -> None:
    plain, monitored = DriftHypotheses(), MonitoredDrift()
    for offer in _locked_stream(seed):
        plain.add(*offer)
        monitored.add(*offer)
    # the fragility: without the check the model stays confidently wrong, refusing every correct match
    _, std = plain.predict(150.0, np.array([90.0]))
    assert _truth_error(plain) > 1.0 and float(std[0]) < 1.0
    # with it: alarm, re-fit from the evidence, and the model ends near the truth, informative
    assert monitored.n_alarms >= 1 and monitored.n_switches >= 1
    _, std = monitored.predict(150.0, np.array([90.0]))
    assert _truth_error(monitored) < 0.2 and float(std[0]) < 0.5


@pytest.mark.parametrize("seed", [0, 1])
def test_a_correct_model_with_a_few_aliases_raises_no_alarm_and_is_unchanged(seed: int) -> None:
    rng = np.random.default_rng(seed)
    plain, monitored = DriftHypotheses(), MonitoredDrift()
    for k in range(60):
        s_then = 5.0 + 3.0 * k
        s_now = s_then + 12.0
        alias = np.pi / 2 * rng.choice([-1, 1, 2]) if k % 8 == 7 else 0.0  # one match in 8: 90° / 180°
        m = _meas(s_now, s_then, rng, bias=alias)
        assert plain.add(s_now, s_then, m) == monitored.add(s_now, s_then, m)
    assert monitored.n_alarms == 0 and monitored.statistic < monitored.threshold
    q = np.array([10.0, 60.0, 120.0])
    for a, b in zip(plain.predict(180.0, q), monitored.predict(180.0, q), strict=True):
        assert np.array_equal(a, b)


def test_the_check_is_deterministic_and_its_statistic_follows_the_cusum() -> None:
    runs = []
    for _ in range(2):
        mon = MonitoredDrift()
        trace = []
        for offer in _locked_stream(3):
            mon.add(*offer)
            trace.append(mon.statistic)
        runs.append((trace, mon.n_alarms, mon.n_switches, mon.predict(150.0, np.array([90.0]))[0][0]))
    assert runs[0] == runs[1]
    trace = runs[0][0]
    assert trace[:3] == [0.0, 0.0, 0.0]  # accepted while vague or consistent: no evidence
    steps = {round(b - a, 9) for a, b in zip(trace[3:8], trace[4:9], strict=False) if b > a}
    assert steps == {round(np.log(0.75 / 0.25), 9)}  # each refusal adds ln(p1/p0)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="p_refuse_ok"):
        MonitoredDrift(p_refuse_ok=0.8, p_refuse_wrong=0.5)
    with pytest.raises(ValueError, match="false_alarm"):
        MonitoredDrift(false_alarm=1.5)
    with pytest.raises(ValidationError):
        VerifyConfig(drift_monitor_p0=0.0)
    with pytest.raises(ValidationError, match="drift_monitor_p0"):
        VerifyConfig(drift_monitor_p0=0.8, drift_monitor_p1=0.75)


def test_the_verifier_uses_the_check_by_config() -> None:
    assert type(Verifier(VerifyConfig()).drift) is MonitoredDrift
    v = Verifier(VerifyConfig(drift_monitor=False))
    assert type(v.drift) is DriftHypotheses
    v = Verifier(VerifyConfig())
    assert isinstance(v.drift, MonitoredDrift) and isinstance(v.drift.judge, PositionJudge)
    assert Verifier(VerifyConfig(drift_tracking=False)).drift is None
