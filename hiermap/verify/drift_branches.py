"""Heading-drift tracking over 2π-branch hypotheses (`hiermap.verify`; our addition, not in the thesis).

The first loop of a log fixes the drift difference E(s_t) − E(s_j) of `hiermap.verify.drift` only
mod 2π while the drift model is still uninformed, and the odometry cannot tell the branches apart
(Intel's first loop, 73 m: the branches −4.28 and +2.00 rad both close the dead-reckoned loop to
2–3 m). `DriftHypotheses` keeps one `HeadingDrift` per plausible branch (plus the model without
that match), scores them on the matches that follow and answers with the best one where they
agree. Cost: at most `max_hypotheses` + 1 drift models, each as in `hiermap.verify.drift`.
"""

from __future__ import annotations

import copy

import numpy as np

from hiermap.se2 import wrap_angle
from hiermap.verify.drift import HeadingDrift


class DriftHypotheses:
    """`HeadingDrift` over a few 2π-branch hypotheses (the first loop of a log is ambiguous).

    A match whose prediction is still ambiguous (std > `max_std_rad`) fixes E(s_t) − E(s_j) only
    mod 2π, and the odometry cannot tell the branches apart (on Intel's first loop, 73 m, the branches
    −4.28 and +2.00 rad both close the dead-reckoned loop to 2–3 m). The first such match splits the
    model into one hypothesis per branch whose implied drift stays within `split_sigmas` prior stds
    (at most `max_hypotheses`), plus the model without that match (the match may be an alias: a
    corridor seen the opposite way also fixes a "branch"); later matches are offered to every
    hypothesis, each scores +1 for an accepted and −1 for a refused measurement, and hypotheses more
    than `prune_margin` below the best are dropped. `predict` answers with the best hypothesis where
    every surviving one agrees with it (mod 2π, within `agree_rad`) and with an uninformative std
    (`AMBIGUOUS_STD_RAD`) where they do not.
    """

    AMBIGUOUS_STD_RAD = 10.0

    def __init__(self, max_hypotheses: int = 5, split_sigmas: float = 2.5, prune_margin: float = 3.0,
                 agree_rad: float = 0.3, **kwargs: float | str) -> None:
        self._kwargs = kwargs
        self.max_hypotheses = int(max_hypotheses)
        self.split_sigmas = float(split_sigmas)
        self.prune_margin = float(prune_margin)
        self.agree_rad = float(agree_rad)
        self.hyps: list[HeadingDrift] = [HeadingDrift(**kwargs)]
        self.scores: list[float] = [0.0]
        self.split = False

    @property
    def best(self) -> HeadingDrift:
        return self.hyps[int(np.argmax(self.scores))]

    @property
    def n_measurements(self) -> int:
        return self.best.n_measurements

    def predict(self, s_now_m: float, s_then_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As `HeadingDrift.predict`, from the best hypothesis; std = AMBIGUOUS_STD_RAD where the
        surviving hypotheses disagree (mod 2π) by more than agree_rad."""
        b = int(np.argmax(self.scores))
        mean, std = self.hyps[b].predict(s_now_m, s_then_m)
        for k, h in enumerate(self.hyps):
            if k != b:
                m2, s2 = h.predict(s_now_m, s_then_m)
                off = np.abs(wrap_angle(m2 - mean)) > self.agree_rad
                std = np.where(off, self.AMBIGUOUS_STD_RAD, np.maximum(std, s2))
        return mean, std

    def drift_at(self, s_m: np.ndarray) -> np.ndarray:
        return self.best.drift_at(s_m)

    n_switches = 0  # re-fits that replaced the hypotheses (`drift_monitor.MonitoredDrift`; none here)

    def add(self, s_now_m: float, s_then_m: float, measured_rad: float, where: tuple | None = None) -> bool:
        """Offer a measurement to every hypothesis (splitting on the first ambiguous one); True when the
        best hypothesis (after the update) took it. `where`: what the registration said about
        position, for a subclass that tests the hypothesis (`MonitoredDrift`); unused here."""
        if not self.split and self.max_hypotheses > 1:
            h = self.hyps[0]
            mean, std = h.predict(s_now_m, np.array([s_then_m]))
            mu, sd = float(mean[0]), float(std[0])
            base = mu + float(wrap_angle(measured_rad - mu))
            ns = [n for n in sorted(range(-3, 4), key=lambda n: abs(base + 2 * np.pi * n - mu))
                  if abs(base + 2 * np.pi * n - mu) <= self.split_sigmas * sd]
            if sd > h.max_std_rad and len(ns) > 1:  # ambiguous: one hypothesis per plausible branch
                self.hyps = [h]  # and the model without this match (it may be an alias)
                for n in ns[: self.max_hypotheses]:
                    c = copy.deepcopy(h)
                    c.add_unwrapped(s_now_m, s_then_m, base + 2 * np.pi * n)
                    self.hyps.append(c)
                self.scores = [0.0] * len(self.hyps)
                self.split = True
                return True
        took = []
        for k, h in enumerate(self.hyps):
            ok = h.add(s_now_m, s_then_m, measured_rad)
            mean, std = h.predict(s_now_m, np.array([s_then_m]))
            if ok:
                self.scores[k] += 1.0
            elif float(std[0]) <= h.max_std_rad:
                self.scores[k] -= 1.0
            took.append(ok)
        top = max(self.scores)
        keep = [k for k in range(len(self.hyps)) if self.scores[k] >= top - self.prune_margin]
        b = int(np.argmax(self.scores))
        best_took = took[b]
        self.hyps = [self.hyps[k] for k in keep]
        self.scores = [self.scores[k] for k in keep]
        return bool(best_took)
