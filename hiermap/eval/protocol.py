"""Scoring one method's matches under the evaluation protocol (method.md §7 "Granularity").

Every method names, per query frame, a *frame* (single-scan peers) or a *node* (ours). Both are
scored at two granularities with the same ground truth:

* **node level** (the headline): a frame-level match is mapped to the node that holds it, using
  OUR segmentation labels for every method; a named node is correct when it holds a frame of t's
  near set (a ground-truth candidate within r and 1 rad of t);
* **frame level**: the named frame itself must be in t's near set. Ours names a frame through
  `hiermap.eval.ours` (the matched node's frame nearest in eigenspace).

Also the localization error of the named (MAP) place on revisits, regardless of confidence:
in nodes, |named − nearest correct node id|; in metres, the distance from t's ground-truth position
to the nearest ground-truth position of a frame in the named node (or of the named frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hiermap.errors import InputError
from hiermap.eval.groundtruth import GroundTruth
from hiermap.eval.scoring import PRCurve, pr_curve

LEVELS = ("frame", "node")


@dataclass(frozen=True)
class Matches:
    """A method's answer per query frame. target: (n,) int64, frame index (level "frame") or node id
    (level "node"), −1 = no match; score: (n,) float64 confidence, higher = more sure."""

    target: np.ndarray
    score: np.ndarray
    level: str

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise InputError(f"Matches.level must be one of {LEVELS}, got {self.level!r}")
        if self.target.shape != self.score.shape or self.target.ndim != 1:
            raise InputError(f"Matches target/score shapes differ: {self.target.shape} vs {self.score.shape}")


def frames_to_nodes(matches: Matches, node_of_frame: np.ndarray) -> Matches:
    """Map a frame-level answer to the node holding each named frame (same scores)."""
    if matches.level == "node":
        return matches
    node_of_frame = np.asarray(node_of_frame, dtype=np.int64)
    tgt = np.where(matches.target >= 0, node_of_frame[np.maximum(matches.target, 0)], -1)
    return Matches(tgt.astype(np.int64), matches.score, "node")


def _node_index(node_of_frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nodes, inv = np.unique(node_of_frame, return_inverse=True)
    return nodes, inv


def correct_mask(gt: GroundTruth, matches: Matches, node_of_frame: np.ndarray) -> np.ndarray:
    """(n,) bool: the match at t is a true positive (implies t is a revisit)."""
    n = gt.n
    if len(matches.target) != n:
        raise InputError(f"matches cover {len(matches.target)} frames but the ground truth has {n}")
    has = matches.target >= 0
    out = np.zeros(n, dtype=bool)
    rows = np.flatnonzero(has)
    if matches.level == "frame":
        tgt = matches.target[rows]
        if np.any(tgt >= n):
            raise InputError(f"a frame-level match names frame {int(tgt.max())} >= n = {n}")
        out[rows] = gt.near[rows, tgt]
        return out
    nodes, inv = _node_index(np.asarray(node_of_frame, dtype=np.int64))
    onehot = np.zeros((n, len(nodes)), dtype=bool)
    onehot[np.arange(n), inv] = True
    near_node = (gt.near.astype(np.uint8) @ onehot.astype(np.uint8)) > 0  # (n, n_nodes)
    col = np.searchsorted(nodes, matches.target[rows])
    known = (col < len(nodes)) & (nodes[np.minimum(col, len(nodes) - 1)] == matches.target[rows])
    out[rows[known]] = near_node[rows[known], col[known]]
    return out


@dataclass(frozen=True)
class LocalizationError:
    """Error of the named place on revisit frames that have a match (any confidence)."""

    n_named: int
    median_nodes: float
    mean_nodes: float
    median_m: float
    mean_m: float

    def summary(self) -> dict[str, float | int]:
        return {
            "loc_n_named": self.n_named,
            "loc_err_nodes_median": self.median_nodes,
            "loc_err_nodes_mean": self.mean_nodes,
            "loc_err_m_median": self.median_m,
            "loc_err_m_mean": self.mean_m,
        }


def localization_error(
    gt: GroundTruth, node_matches: Matches, node_of_frame: np.ndarray
) -> LocalizationError:
    """Localization error of the named node on ground-truth revisits (in node ids and metres)."""
    node_of_frame = np.asarray(node_of_frame, dtype=np.int64)
    rev = np.flatnonzero(gt.revisit & (node_matches.target >= 0))
    err_nodes, err_m = [], []
    xy = gt.poses[:, :2]
    for t in rev:
        named = node_matches.target[t]
        correct_nodes = np.unique(node_of_frame[gt.near[t]])
        err_nodes.append(float(np.min(np.abs(correct_nodes - named))))
        members = np.flatnonzero(node_of_frame == named)
        if len(members):
            err_m.append(float(np.min(np.hypot(*(xy[members] - xy[t]).T))))

    def stat(v: list[float], f) -> float:  # noqa: ANN001
        return float(f(v)) if v else float("nan")

    return LocalizationError(
        len(rev),
        stat(err_nodes, np.median),
        stat(err_nodes, np.mean),
        stat(err_m, np.median),
        stat(err_m, np.mean),
    )


@dataclass(frozen=True)
class MethodScores:
    curve: PRCurve
    localization: LocalizationError
    ms_per_frame: float

    def summary(self) -> dict[str, float | int]:
        return {**self.curve.summary(), **self.localization.summary(), "ms_per_frame": self.ms_per_frame}


def score_method(
    gt: GroundTruth, matches: Matches, node_of_frame: np.ndarray, ms_per_frame: float = float("nan")
) -> MethodScores:
    """PR curve and localization error of one method at the granularity of `matches`.

    For node-level scoring of a frame-level answer, pass `frames_to_nodes(matches, node_of_frame)`.
    """
    correct = correct_mask(gt, matches, node_of_frame)
    curve = pr_curve(matches.score, matches.target >= 0, correct, gt.n_revisits)
    node_m = frames_to_nodes(matches, node_of_frame)
    return MethodScores(curve, localization_error(gt, node_m, node_of_frame), float(ms_per_frame))
