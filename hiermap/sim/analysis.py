"""Ground-truth facts about a simulated run: where the vehicle revisits a place (loop situations).

A frame `i` revisits an earlier frame `j` when the ground-truth positions are within `radius_m`
and the vehicle really left `j` in between (some pose between j and i is more than `away_m` from
p_j). The revisit is "opposite" when the headings differ by more than `opposite_rad` (default 120°).
Used by the simulator's tests and docs to show that routes revisit places from both directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Revisits:
    """query (n,) frame indices, match (n,) the earliest earlier frame revisited, opposite (n,) bool."""

    query: np.ndarray
    match: np.ndarray
    opposite: np.ndarray


def find_revisits(
    gt_poses: np.ndarray, radius_m: float = 3.0, away_m: float = 10.0, opposite_rad: float = 2.0944
) -> Revisits:
    """gt_poses (N, 3) world poses -> the revisiting frames (see module doc)."""
    xy = np.asarray(gt_poses, np.float64)[:, :2]
    th = np.asarray(gt_poses, np.float64)[:, 2]
    tree = cKDTree(xy)
    q, m, o = [], [], []
    for i, cand in enumerate(tree.query_ball_point(xy, radius_m)):
        for j in sorted(c for c in cand if c < i):
            if np.max(np.hypot(*(xy[j:i] - xy[j]).T)) > away_m:
                dth = abs((th[i] - th[j] + np.pi) % (2 * np.pi) - np.pi)
                q.append(i)
                m.append(j)
                o.append(dth > opposite_rad)
                break
    return Revisits(np.array(q, np.int64), np.array(m, np.int64), np.array(o, bool))
