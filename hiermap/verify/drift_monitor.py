"""Consistency check of the heading-drift hypothesis: a CUSUM test and a re-fit (`hiermap.verify`; ours).

The drift model of `hiermap.verify.drift_branches` can lock onto a confidently wrong hypothesis:
a few early wrong matches (aliases at 90° or 180° accepted while the model was still vague, or a
2π branch picked from them) give it a small predicted std, and from then on its gate refuses the
correct matches that would contradict it (ACES with the position factor off, CSAIL at free-space
power 6: predictions 1–2 rad off the truth at a std of 0.15–0.8 rad; docs/evaluation.md §6). The
refusals are the evidence, and `MonitoredDrift` watches them with a one-sided CUSUM (Page 1954) on
the Bernoulli outcome of every *informative* offer (one whose prediction std ≤ `max_std_rad`):

    S ← max(0, S + ln(p1/p0))        on a refusal,
    S ← max(0, S + ln((1−p1)/(1−p0))) on an acceptance,

p0 the refusal probability of a confident match under a correct model (the alias rate), p1 under a
wrong one. An alarm is raised when S ≥ h = ln(1/α). Under H0 (independent offers refused with
probability ≤ p0) the likelihood ratio is a non-negative supermartingale, so each excursion of S
from 0 reaches h with probability ≤ α (Ville's inequality) and the mean number of informative offers
between false alarms is ≥ 1/α (Lorden 1971). Aliases come in runs (Infinite Corridor's 180° ones),
so the real rate is higher; a false alarm costs a re-fit, not a wrong model (the re-fit only wins by
explaining more), and after each re-fit the incumbent survives the alarm level doubles (the next
false alarm then has probability ≤ α^(2^k)), back to h after a switch.

On an alarm the branch choice is re-opened: two challengers are built from scratch as new
`DriftHypotheses` from the recent offers (at most `history`): (a) the offers since S last left 0
(CUSUM's estimate of the change point: the evidence against the incumbent) first, then the older
ones, newest first, so the gates and the 2π-branch split are decided by the new evidence rather
than by the early matches; (b) the evidence alone. Each model is scored by the offers it explains:
informative prediction, measurement within its gate and, with a judge (`PositionJudge`, the
verifier's), the registration's translation consistent with the dead reckoning corrected by that
model. The better challenger replaces the incumbent's hypotheses when it explains at least `margin`
more offers and at least ⌈h / ln(p1/p0)⌉ (the fewest refusals that raise an alarm). S restarts at 0.
Deterministic: no randomness, the order of the replay is fixed. Cost: per alarm, two replays of ≤
`history` offers (each as `DriftHypotheses.add`) and three scorings (0.3–1 s on Infinite Corridor's
1.9 km with 400 offers; nothing between alarms but one prediction per offer).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from hiermap.se2 import relative
from hiermap.verify.config import VerifyConfig
from hiermap.verify.drift_branches import DriftHypotheses
from hiermap.verify.factors import position_tolerance_m
from hiermap.verify.passes import CorrectedOdometry


class Offer(NamedTuple):
    """One measurement offered to the drift model: E(s_now) − E(s_then) ≈ measured_rad (mod 2π), and
    what the registration said about position (`where`: opaque to this module, read by the judge)."""

    s_now_m: float
    s_then_m: float
    measured_rad: float
    where: tuple | None = None


# per offer: position consistent with the model, given its predicted drift std (rad) per offer
Judge = Callable[[DriftHypotheses, list[Offer], np.ndarray], list[bool]]


class MonitoredDrift(DriftHypotheses):
    """`DriftHypotheses` whose hypothesis is tested online (CUSUM over refusals) and re-fitted on alarm.

    p_refuse_ok / p_refuse_wrong: refusal probability of an informative confident match under a
    correct / a wrong model; false_alarm: α (threshold ln(1/α)); history: offers kept for the re-fit;
    judge: independent (position) evidence for the re-fit's comparison (None: heading alone).
    The other arguments are `DriftHypotheses`'s.
    """

    def __init__(self, max_hypotheses: int = 5, p_refuse_ok: float = 0.25, p_refuse_wrong: float = 0.75,
                 false_alarm: float = 0.01, history: int = 400, margin: int = 1,
                 judge: Judge | None = None, **kwargs: float | str) -> None:
        if not (0.0 < p_refuse_ok < p_refuse_wrong < 1.0):
            raise ValueError(f"need 0 < p_refuse_ok ({p_refuse_ok}) < p_refuse_wrong ({p_refuse_wrong}) < 1")
        if not (0.0 < false_alarm < 1.0) or history < 1:
            raise ValueError(f"need 0 < false_alarm ({false_alarm}) < 1 and history ({history}) >= 1")
        super().__init__(max_hypotheses, **kwargs)
        self.llr_refused = math.log(p_refuse_wrong / p_refuse_ok)
        self.llr_accepted = math.log((1.0 - p_refuse_wrong) / (1.0 - p_refuse_ok))
        self.threshold = math.log(1.0 / false_alarm)
        self.min_support = math.ceil(self.threshold / self.llr_refused)  # fewest refusals raising an alarm
        self.history = int(history)
        self.margin = int(margin)
        self.statistic = 0.0  # S
        self.level = self.threshold  # the current alarm level: h, doubled after each re-fit not taken
        self._offers: list[Offer] = []
        self.judge = judge
        self._since_zero = 0  # offers (at the end of _offers) since S was last 0
        self.n_alarms = 0
        self.n_switches = 0
        self.last_refit = (0, 0)  # offers the last challenger / incumbent explained

    def add(self, s_now_m: float, s_then_m: float, measured_rad: float, where: tuple | None = None) -> bool:
        """As `DriftHypotheses.add`, then the CUSUM step (informative offers only) and, on alarm, the
        re-fit; True when the best hypothesis took the measurement."""
        _, std = self.predict(s_now_m, np.array([s_then_m]))
        informative = float(std[0]) <= self.best.max_std_rad
        took = super().add(s_now_m, s_then_m, measured_rad)
        self._offers.append(Offer(float(s_now_m), float(s_then_m), float(measured_rad), where))
        if len(self._offers) > self.history:
            del self._offers[0]
        if informative:
            self.statistic = max(0.0, self.statistic + (self.llr_accepted if took else self.llr_refused))
        self._since_zero = 0 if self.statistic == 0.0 else min(self._since_zero + 1, len(self._offers))
        if self.statistic >= self.level:
            self._refit()
        return took

    def explained(self, model: DriftHypotheses, offers: list[Offer]) -> int:
        """Offers whose measurement `model` predicts informatively and within its gate (the test of
        `HeadingDrift.add`: `accepts`) and, with a judge, whose position the judge finds consistent
        with the model."""
        h = model.best
        if not offers:
            return 0
        pred = [model.predict(o.s_now_m, np.array([o.s_then_m])) for o in offers]
        mean = np.array([float(m[0]) for m, _ in pred])
        std = np.array([float(sd[0]) for _, sd in pred])
        ok = h.accepts(mean, std, np.array([o.measured_rad for o in offers]))
        if self.judge is not None and ok.any():
            ok &= np.asarray(self.judge(model, offers, std), bool)
        return int(ok.sum())

    def _replay(self, offers: list[Offer]) -> DriftHypotheses:
        model = DriftHypotheses(self.max_hypotheses, self.split_sigmas, self.prune_margin, self.agree_rad,
                                **self._kwargs)
        for o in offers:
            model.add(o.s_now_m, o.s_then_m, o.measured_rad)
        return model

    def _refit(self) -> None:
        """Re-open the branch choice: two challengers, the offers replayed into a new `DriftHypotheses`
        (the evidence since S left 0 first, then the older ones, newest first) and the evidence alone;
        the one explaining more of the offers replaces the incumbent when it explains at least
        `margin` more than the incumbent does and at least `min_support` (the fewest refusals that can
        raise an alarm: a re-fit is not taken on less evidence than the test needed)."""
        self.n_alarms += 1
        k = self._since_zero
        window, rest = self._offers[len(self._offers) - k:], self._offers[: len(self._offers) - k]
        best, best_n = None, -1
        for challenger in (self._replay(window + rest[::-1]), self._replay(window)):
            n = self.explained(challenger, self._offers)
            if n > best_n:
                best, best_n = challenger, n
        self.last_refit = (best_n, self.explained(self, self._offers))
        if best is not None and best_n >= max(self.last_refit[1] + self.margin, self.min_support):
            self.hyps, self.scores, self.split = best.hyps, best.scores, best.split
            self.n_switches += 1
            self.level = self.threshold
        else:  # the incumbent held: the next alarm needs twice the evidence (false alarm ≤ α^(2^k))
            self.level *= 2.0
        self.statistic = 0.0
        self._since_zero = 0


class PositionJudge:
    """Position evidence for `MonitoredDrift`'s comparison: an offer's registration translation against
    the dead reckoning corrected by the model under test (`CorrectedOdometry.trajectory`), with the
    position factor's tolerance (`hiermap.verify.factors.position_tolerance_m`) + `drift_pos_decay_m`.
    Heading alone cannot tell a model π off with true matches from a right model with π aliases; the
    corrected positions can (an alias 20–100 m away registers with a small offset). Offers carry
    `where` = (index of the current frame in the store, index of the matched frame, x_m, y_m of the
    registration); one whose current frame is not stored yet counts as consistent (heading evidence
    only)."""

    def __init__(self, codom: CorrectedOdometry, cfg: VerifyConfig) -> None:
        self.codom = codom
        self.cfg = cfg

    def __call__(self, model: DriftHypotheses, offers: list[Offer], std_rad: np.ndarray) -> list[bool]:
        """Per offer (std_rad (n,): the model's predicted drift std of each): position consistent."""
        cfg = self.cfg
        pc = self.codom.trajectory(model)
        out = []
        for o, sd in zip(offers, std_rad, strict=True):
            if o.where is None or o.where[0] >= len(pc):
                out.append(True)
                continue
            t, j, x_m, y_m = o.where
            rel = relative(pc[j], pc[t])
            gone_m = max(0.0, o.s_now_m - o.s_then_m)
            tol = position_tolerance_m(cfg, float(sd), gone_m) + cfg.drift_pos_decay_m
            out.append(bool(np.hypot(rel[0] - x_m, rel[1] - y_m) <= tol))
        return out
