"""Precision–recall scoring of loop-closure matches (method.md §7 "Scores").

A method names, for each query frame t, at most one match (a frame index or a node id) with a
confidence (higher = more sure). Sweeping a threshold τ over the confidences, the method *claims* a
loop at every frame with a match and confidence ≥ τ. A claim is

* a **true positive** when t is a ground-truth revisit and the match is correct (the named frame, or
  some frame of the named node, is in t's near set: a candidate within r and 1 rad);
* a **false positive** otherwise — a wrong place on a revisit frame, *and any claim on a frame that
  is not a revisit*.

Recall is TP / (number of ground-truth revisits), so a revisit with no correct claim is a miss;
precision is TP / (TP + FP). From the curve (one point per distinct confidence value, ties grouped):

* `recall_at_100p`: the highest recall among points with FP = 0 (0 if the most confident claim is
  wrong);
* `f1_max`: max over points of 2PR/(P+R);
* `pr_auc`: average precision Σ_k (R_k − R_{k−1})·P_k over the points in decreasing τ with R_0 = 0
  (the step-wise area under the curve; recall never reached contributes 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hiermap.errors import InputError


@dataclass(frozen=True)
class PRCurve:
    """One point per distinct threshold, in decreasing threshold order (arrays of shape (m,))."""

    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    n_revisits: int

    @property
    def recall_at_100p(self) -> float:
        ok = self.fp == 0
        return float(self.recall[ok].max()) if ok.any() else 0.0

    @property
    def f1_max(self) -> float:
        p, r = self.precision, self.recall
        with np.errstate(invalid="ignore", divide="ignore"):
            f1 = np.where(p + r > 0, 2 * p * r / (p + r), 0.0)
        return float(f1.max()) if len(f1) else 0.0

    @property
    def f1_max_threshold(self) -> float:
        """The confidence threshold at which F1 is largest (+inf when nothing is claimed)."""
        p, r = self.precision, self.recall
        if not len(p):
            return float("inf")
        with np.errstate(invalid="ignore", divide="ignore"):
            f1 = np.where(p + r > 0, 2 * p * r / (p + r), 0.0)
        return float(self.thresholds[int(np.argmax(f1))])

    @property
    def pr_auc(self) -> float:
        if not len(self.recall):
            return 0.0
        dr = np.diff(np.concatenate([[0.0], self.recall]))
        return float(np.sum(dr * self.precision))

    def summary(self) -> dict[str, float | int]:
        return {
            "recall_at_100p": self.recall_at_100p,
            "f1_max": self.f1_max,
            "pr_auc": self.pr_auc,
            "n_revisits": int(self.n_revisits),
            "n_claims": int(self.tp[-1] + self.fp[-1]) if len(self.tp) else 0,
        }


def pr_curve(score: np.ndarray, has_match: np.ndarray, correct: np.ndarray, n_revisits: int) -> PRCurve:
    """PR curve from per-frame confidences.

    score: (n,) float confidence; has_match: (n,) bool, the method named a match at t (frames
    without a match, or with a non-finite score, are never claimed); correct: (n,) bool, the match
    at t is a true positive (must imply t is a revisit); n_revisits: number of ground-truth revisits.
    """
    score = np.asarray(score, dtype=np.float64)
    has_match = np.asarray(has_match, dtype=bool)
    correct = np.asarray(correct, dtype=bool)
    if not (score.shape == has_match.shape == correct.shape) or score.ndim != 1:
        raise InputError(
            f"score, has_match, correct must be 1-D of equal shape, got {score.shape}, "
            f"{has_match.shape}, {correct.shape}"
        )
    if n_revisits < 0:
        raise InputError(f"n_revisits must be >= 0, got {n_revisits}")
    claim = has_match & np.isfinite(score)
    s = score[claim]
    c = correct[claim]
    order = np.argsort(-s, kind="stable")
    s, c = s[order], c[order]
    tp_cum = np.cumsum(c)
    fp_cum = np.cumsum(~c)
    # keep the last index of every run of equal scores (ties are claimed together)
    last = np.flatnonzero(np.concatenate([s[1:] != s[:-1], [True]])) if len(s) else np.zeros(0, int)
    tp = tp_cum[last].astype(np.int64)
    fp = fp_cum[last].astype(np.int64)
    precision = tp / np.maximum(tp + fp, 1)
    recall = tp / n_revisits if n_revisits > 0 else np.zeros(len(tp))
    return PRCurve(s[last], precision, recall, tp, fp, int(n_revisits))
