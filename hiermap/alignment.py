"""Viewpoint alignment before projection (thesis §3.6.9, eq 3.37–3.40, Fig 3.38–3.42).

The heading of a point set is the Hough angle voted by most points (α resolution 5°, ρ resolution
0.4 m, Fig 3.39); the x offset comes from the first moment (eq 3.40). Decision: the pipeline's stages
talk only through the wire, and the submap Gaussians are built from the same preprocessed frames,
so every scan is aligned onto ONE common viewpoint instead of onto each candidate submap: rotate its
points so the Hough heading lies along +x (the smaller of the two 180°-ambiguous turns), shift them in
x so their first moment matches the running mean of all aligned scans, and re-sample into the
original beam grid (nearest return per beam; no return = max range). Switchable; default off
(see docs/method-impl.md for the measurement).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hiermap.types import Frame


class AlignmentConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = False
    hough_alpha_deg: float = Field(5.0, gt=0, le=90)
    hough_rho_m: float = Field(0.4, gt=0)
    align_x: bool = True


def hough_heading(points: np.ndarray, alpha_deg: float = 5.0, rho_m: float = 0.4) -> float:
    """Direction (rad, in [-π/2, π/2)) of the line voted by most of the (n, 2) points (metres)."""
    if points.shape[0] < 2:
        return 0.0
    alphas = np.deg2rad(np.arange(0.0, 180.0, alpha_deg))
    rho = points @ np.vstack([np.cos(alphas), np.sin(alphas)])  # (n, n_alpha)
    bins = np.floor(rho / rho_m).astype(np.int64)
    votes = np.empty(alphas.shape[0])
    for k in range(alphas.shape[0]):
        _, cnt = np.unique(bins[:, k], return_counts=True)
        votes[k] = cnt.max()
    normal = alphas[int(np.argmax(votes))]
    direction = normal + np.pi / 2
    return float((direction + np.pi / 2) % np.pi - np.pi / 2)


def resample_beams(points: np.ndarray, angle_min_rad: float, angle_increment_rad: float, n_beams: int,
                   max_range_m: float) -> np.ndarray:
    """(n_beams,) ranges: nearest of the (n, 2) body-frame points falling in each beam; else max range."""
    out = np.full(n_beams, max_range_m)
    if points.shape[0] == 0:
        return out
    r = np.hypot(points[:, 0], points[:, 1])
    bearing = np.arctan2(points[:, 1], points[:, 0])
    k = np.rint((bearing - angle_min_rad) / angle_increment_rad).astype(np.int64)
    ok = (k >= 0) & (k < n_beams)
    np.minimum.at(out, k[ok], np.minimum(r[ok], max_range_m))
    return out


class ViewpointAligner:
    """Aligns cleaned scans onto the common viewpoint (stateful only through the running x moment)."""

    def __init__(self, cfg: AlignmentConfig = AlignmentConfig()) -> None:
        self.cfg = cfg
        self._sum_x = 0.0
        self._n = 0

    def align(self, ranges_m: np.ndarray, frame: Frame) -> np.ndarray:
        """(d,) aligned ranges of a cleaned (d,) scan of `frame`'s geometry."""
        d = ranges_m.shape[0]
        ang = frame.angle_min_rad + frame.angle_increment_rad * np.arange(d)
        ok = (ranges_m > 0) & (ranges_m < frame.max_range_m)
        pts = np.column_stack([ranges_m[ok] * np.cos(ang[ok]), ranges_m[ok] * np.sin(ang[ok])])
        if pts.shape[0] < 3:
            return ranges_m.copy()
        h = hough_heading(pts, self.cfg.hough_alpha_deg, self.cfg.hough_rho_m)
        c, s = np.cos(-h), np.sin(-h)
        pts = pts @ np.array([[c, s], [-s, c]])
        if self.cfg.align_x:
            mx = float(pts[:, 0].mean())
            ref = self._sum_x / self._n if self._n else mx
            self._sum_x += mx
            self._n += 1
            pts = pts + np.array([ref - mx, 0.0])
        return resample_beams(pts, frame.angle_min_rad, frame.angle_increment_rad, d, frame.max_range_m)
