"""Viewpoint alignment before projection (thesis §3.6.9, eq 3.37–3.40, Fig 3.38–3.42).

The heading of a point set is the Hough angle voted by most points (α resolution 5°, ρ resolution
0.4 m, Fig 3.39); the x offset comes from the first moment (eq 3.40). Decision: the pipeline's stages
talk only through the wire, and the submap Gaussians are built from the same preprocessed frames,
so every scan is aligned onto ONE common viewpoint instead of onto each candidate submap: rotate its
points so the Hough line lies along the x axis, shift them in x so their first moment matches the
running mean of all aligned scans, and re-sample into the original beam grid (nearest return per
beam; no return = max range). Switchable; default off (see docs/method-impl.md §4 for the measurement).

A line has a direction only modulo 180°, and in a Manhattan building the dominant line may be either
wall family, so the turn that brings it onto x is one of four, −h + k·90° (k = 0..3). `resolve`:

* "smaller": the smaller of the two 180°-ambiguous turns (|turn| ≤ 90°; the first implementation:
  scans 90° or 180° apart in the same place can end up in different orientations);
* "moment": the candidate that puts the points' first moment (centroid) nearest to +x — it turns
  with the points, so a point set rotated by any multiple of the Hough resolution (180° included)
  aligns back onto the same orientation;
* "nearest": the candidate of smallest magnitude (|turn| ≤ 45°: the walls snapped onto the axes with
  the least turn). A turn carries points out of a 180° scanner's field of view (a 90° turn loses half
  the scan), so this keeps the most of each scan; scans of one place up to ±45° off an axis align alike;
* "profile": the candidate whose re-sampled range profile correlates best (Pearson) with the
  running mean of the aligned profiles (the common viewpoint); the first scan uses "moment".
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hiermap.se2 import wrap_angle
from hiermap.types import Frame

QUARTER_TURNS = np.array([0.0, 0.5, 1.0, 1.5]) * np.pi


class AlignmentConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = False
    hough_alpha_deg: float = Field(5.0, gt=0, le=90)
    hough_rho_m: float = Field(0.4, gt=0)
    align_x: bool = True
    resolve: str = Field("moment", pattern="^(smaller|moment|nearest|profile)$",
                         description="which of the four 90°-ambiguous turns: smaller (|turn| <= 90°, "
                         "mod 180° only), moment (centroid nearest +x), nearest (|turn| <= 45°), "
                         "profile (best correlation with the running mean aligned profile)")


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


def candidate_turns(heading_rad: float) -> np.ndarray:
    """(4,) turns (rad, in [-π, π)) that bring a line of direction `heading_rad` onto the x axis."""
    return wrap_angle(-heading_rad + QUARTER_TURNS)


def moment_turn(points: np.ndarray, turns_rad: np.ndarray) -> float:
    """The turn of `turns_rad` (k,) that puts the centroid of the (n, 2) points nearest to +x."""
    c = points.mean(axis=0)
    bearing = float(np.arctan2(c[1], c[0]))
    return float(turns_rad[int(np.argmin(np.abs(wrap_angle(bearing + turns_rad))))])


def rotate(points: np.ndarray, turn_rad: float) -> np.ndarray:
    """(n, 2) points turned by `turn_rad` (counter-clockwise) about the origin."""
    c, s = np.cos(turn_rad), np.sin(turn_rad)
    return points @ np.array([[c, s], [-s, c]])


def resample_beams(points: np.ndarray, angle_min_rad: float, angle_increment_rad: float, n_beams: int,
                   max_range_m: float) -> np.ndarray:
    """(n_beams,) ranges: nearest of the (n, 2) body-frame points falling in each beam; else max range.

    A full-circle grid (n_beams · increment ≥ 2π) wraps, so no bearing falls off its end."""
    out = np.full(n_beams, max_range_m)
    if points.shape[0] == 0:
        return out
    r = np.hypot(points[:, 0], points[:, 1])
    bearing = np.arctan2(points[:, 1], points[:, 0])
    full_circle = n_beams * angle_increment_rad >= 2.0 * np.pi - 1e-9
    rel = (bearing - angle_min_rad) % (2.0 * np.pi) if full_circle else bearing - angle_min_rad
    k = np.rint(rel / angle_increment_rad).astype(np.int64)
    if full_circle:
        k %= n_beams
    ok = (k >= 0) & (k < n_beams)
    np.minimum.at(out, k[ok], np.minimum(r[ok], max_range_m))
    return out


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a @ a) * (b @ b)))
    return float(a @ b) / den if den > 0 else -1.0


class ViewpointAligner:
    """Aligns cleaned scans onto the common viewpoint (state: the running x moment and mean profile)."""

    def __init__(self, cfg: AlignmentConfig = AlignmentConfig()) -> None:
        self.cfg = cfg
        self._sum_x = 0.0
        self._n = 0
        self._profile_sum: np.ndarray | None = None  # (d,) sum of the aligned profiles ("profile")
        self._n_profiles = 0

    def turn(self, pts: np.ndarray, frame: Frame, d: int) -> float:
        """The turn (rad) that aligns the (n, 2) body-frame points, per `cfg.resolve`."""
        h = hough_heading(pts, self.cfg.hough_alpha_deg, self.cfg.hough_rho_m)
        if self.cfg.resolve == "smaller":
            return -h
        turns = candidate_turns(h)
        if self.cfg.resolve == "nearest":
            return float(turns[int(np.argmin(np.abs(turns)))])
        if self.cfg.resolve == "moment" or self._profile_sum is None or self._profile_sum.shape[0] != d:
            return moment_turn(pts, turns)
        ref = self._profile_sum / self._n_profiles
        scores = [_pearson(resample_beams(rotate(pts, t), frame.angle_min_rad, frame.angle_increment_rad, d,
                                          frame.max_range_m), ref) for t in turns]
        return float(turns[int(np.argmax(scores))])

    def align(self, ranges_m: np.ndarray, frame: Frame) -> np.ndarray:
        """(d,) aligned ranges of a cleaned (d,) scan of `frame`'s geometry."""
        d = ranges_m.shape[0]
        ang = frame.angle_min_rad + frame.angle_increment_rad * np.arange(d)
        ok = (ranges_m > 0) & (ranges_m < frame.max_range_m)
        pts = np.column_stack([ranges_m[ok] * np.cos(ang[ok]), ranges_m[ok] * np.sin(ang[ok])])
        if pts.shape[0] < 3:
            return ranges_m.copy()
        pts = rotate(pts, self.turn(pts, frame, d))
        if self.cfg.align_x:
            mx = float(pts[:, 0].mean())
            ref = self._sum_x / self._n if self._n else mx
            self._sum_x += mx
            self._n += 1
            pts = pts + np.array([ref - mx, 0.0])
        out = resample_beams(pts, frame.angle_min_rad, frame.angle_increment_rad, d, frame.max_range_m)
        if self.cfg.resolve == "profile":
            self._profile_sum = out.copy() if self._profile_sum is None else self._profile_sum + out
            self._n_profiles += 1
        return out
