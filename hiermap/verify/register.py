"""Scan-to-scan registration with a verification score (2D point-to-point ICP, Besl & McKay 1992).

`register(src, target, tree, cfg)` runs a short coarse ICP (`coarse_iter` iterations) from each
initial rotation in `init_rotations_rad` (a revisit faces within 1 rad of the old pass, a single
start misses the larger turns), refines the best start with `refine_iter` more iterations, and
scores the result `inlier_ratio / max(rms_m, rms_floor_m)` (`hiermap.peers.icp`, the same score as the
hist_icp peer). The ICP transform T maps the current scan's points onto the stored scan, i.e. it is
the pose of the current sensor in the stored frame's sensor frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from hiermap.peers.icp import icp, se2
from hiermap.verify.config import VerifyConfig


@dataclass(frozen=True)
class Registration:
    """pose: (3,) x_m, y_m, theta_rad of the source sensor in the target frame; score as above."""

    pose: np.ndarray
    inlier_ratio: float
    rms_m: float
    score: float


def register(src: np.ndarray, target: np.ndarray, tree: cKDTree | None, cfg: VerifyConfig) -> Registration:
    """Register src (m, 2) metres onto target (k, 2) with KD-tree `tree`; score 0 when either has < 3."""
    if tree is None or len(src) < 3 or len(target) < 3:
        return Registration(np.zeros(3), 0.0, 0.0, 0.0)
    starts = [icp(src, tree, target, se2(0.0, 0.0, rot), cfg.coarse_iter, cfg.max_corr_m, cfg.inlier_m)
              for rot in cfg.init_rotations_rad]
    best = max(starts, key=lambda r: (r.inlier_ratio, -r.rms_m))
    res = icp(src, tree, target, best.T, cfg.refine_iter, cfg.max_corr_m, cfg.inlier_m) \
        if cfg.refine_iter > 0 else best
    if res.inlier_ratio <= 0.0 or not np.isfinite(res.rms_m):
        return Registration(_pose(res.T), 0.0, 0.0, 0.0)
    score = res.inlier_ratio / max(res.rms_m, cfg.rms_floor_m)
    return Registration(_pose(res.T), float(res.inlier_ratio), float(res.rms_m), float(score))


def _pose(T: np.ndarray) -> np.ndarray:
    """(3,) x_m, y_m, theta_rad of a (3, 3) homogeneous 2D transform."""
    return np.array([T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0])])
