"""Ground truth of the evaluation protocol (method.md §7): travelled path, candidates, revisits.

Everything here reads only the reference poses (`Frame.gt_pose`: GPS or a SLAM-corrected log),
never the algorithm's outputs. Definitions, for query frame t and radius r:

* travelled-path distance `s_t = Σ_{k≤t} ‖p_k − p_{k−1}‖` along the ground-truth positions (m);
* **candidates** of t: frames j with `s_t − s_j > exclusion_m` (default 10 m, one node). Because `s`
  is non-decreasing they are the prefix `j < n_candidates[t]`;
* **near set** of t: candidates j with `‖p_j − p_t‖ ≤ r` AND `|wrap(θ_j − θ_t)| ≤ heading_tol_rad`
  (default 1 rad: a 180° scanner cannot see a place it passes in the opposite direction);
* t is a **ground-truth revisit** when its near set is not empty.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hiermap.errors import InputError
from hiermap.se2 import wrap_angle
from hiermap.types import Frame


def travelled_m(xy_m: np.ndarray) -> np.ndarray:
    """Cumulative path length (n,) in metres of a polyline of positions `xy_m` (n, 2); s_0 = 0."""
    xy = np.asarray(xy_m, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InputError(f"xy_m must have shape (n, 2), got {xy.shape}")
    if len(xy) == 0:
        return np.zeros(0)
    steps = np.hypot(*np.diff(xy, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(steps)])


def odometry_travelled_m(frames: Sequence[Frame]) -> np.ndarray:
    """Travelled distance (n,) from the odometry increments only (what a method may use)."""
    deltas = np.array([f.odom_delta[:2] for f in frames], dtype=np.float64).reshape(-1, 2)
    steps = np.hypot(deltas[:, 0], deltas[:, 1])
    if len(steps):
        steps[0] = 0.0
    return np.cumsum(steps)


def n_candidates(travelled: np.ndarray, exclusion_m: float) -> np.ndarray:
    """For each t, the number k_t of candidate frames: j is a candidate iff j < k_t (shape (n,))."""
    s = np.asarray(travelled, dtype=np.float64)
    # j candidate  <=>  s_j < s_t - exclusion_m ; s is non-decreasing so this is a prefix.
    return np.searchsorted(s, s - float(exclusion_m), side="left").astype(np.int64)


@dataclass(frozen=True)
class GroundTruth:
    """Reference trajectory and the revisit structure for one radius.

    poses: (n, 3) x_m, y_m, theta_rad; travelled: (n,) m; n_cand: (n,) candidate prefix lengths;
    near: (n, n) bool, near[t, j] = j is a candidate of t within radius_m and heading_tol_rad.
    """

    poses: np.ndarray
    travelled: np.ndarray
    n_cand: np.ndarray
    near: np.ndarray
    radius_m: float
    heading_tol_rad: float
    exclusion_m: float

    @property
    def n(self) -> int:
        return int(self.poses.shape[0])

    @property
    def revisit(self) -> np.ndarray:
        """(n,) bool: frame t is a ground-truth revisit."""
        return self.near.any(axis=1)

    @property
    def n_revisits(self) -> int:
        return int(self.revisit.sum())


def gt_poses(frames: Sequence[Frame]) -> np.ndarray:
    """Stack `gt_pose` of every frame into (n, 3); raise InputError naming the first frame without one."""
    out = np.empty((len(frames), 3), dtype=np.float64)
    for i, f in enumerate(frames):
        if f.gt_pose is None:
            raise InputError(
                f"frame seq={f.seq} (index {i}) has no gt_pose; evaluation needs reference poses "
                "(GPS or a SLAM-corrected log) on every frame"
            )
        out[i] = f.gt_pose
    if not np.all(np.isfinite(out)):
        bad = int(np.flatnonzero(~np.isfinite(out).all(axis=1))[0])
        raise InputError(f"gt_pose of frame index {bad} is not finite: {out[bad].tolist()}")
    return out


def build_ground_truth(
    poses: np.ndarray, radius_m: float = 3.0, heading_tol_rad: float = 1.0, exclusion_m: float = 10.0
) -> GroundTruth:
    """Revisit structure (method.md §7) from reference poses (n, 3)."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise InputError(f"poses must have shape (n, 3), got {poses.shape}")
    for name, v in (("radius_m", radius_m), ("heading_tol_rad", heading_tol_rad)):
        if not v > 0:
            raise InputError(f"{name} must be > 0, got {v}")
    if not exclusion_m >= 0:
        raise InputError(f"exclusion_m must be >= 0, got {exclusion_m}")
    s = travelled_m(poses[:, :2])
    k = n_candidates(s, exclusion_m)
    n = len(poses)
    dist = np.hypot(poses[:, None, 0] - poses[None, :, 0], poses[:, None, 1] - poses[None, :, 1])
    dhead = np.abs(wrap_angle(poses[:, None, 2] - poses[None, :, 2]))
    cand = np.arange(n)[None, :] < k[:, None]
    near = cand & (dist <= radius_m) & (dhead <= heading_tol_rad)
    return GroundTruth(poses, s, k, near, float(radius_m), float(heading_tol_rad), float(exclusion_m))
