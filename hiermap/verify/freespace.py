"""Free-space (negative-information) consistency of a registration (`hiermap.verify`; not in the thesis).

A laser beam that returns at range r says the space along it, up to r, is empty. After the current
scan is registered to a stored scan, the stored scan's points are moved into the current sensor frame
(and the current points into the stored frame): a point that lands where the other scan's beam at that
bearing saw clearly *past* it (`point range < beam range − margin`) contradicts the registration
(the classic test of occupancy-grid scan matching, e.g. Thrun, Burgard & Fox, *Probabilistic Robotics*
§6.4 beam model; here as a ratio). It is what an aliased corridor stretch fails: the walls match with
inlier ratio 0.9 and RMS 3 cm, but one scan sees the corridor's end, a door or a crossing where the
other saw through.

Each scan keeps a compact polar profile (`polar_profile`): `n_bins` equal bearing bins over the full
circle [−π, π), the smallest valid range of the bin's beams, float16 metres, 0 where no beam of the bin
returned (unknown: no evidence). The test erodes the profile by one bin each side (the smallest of the
bin and its neighbours), so bearing quantisation and depth edges do not read as seen-through space.
`violation_ratio` is the fraction of points with a known bin that violate; `freespace_factor` combines
both directions into the score factor (1 − max(v_cur→stored, v_stored→cur))^power.
"""

from __future__ import annotations

import numpy as np

from hiermap.types import Frame


def polar_profile(frame: Frame, n_bins: int, no_return_m: float = 0.0) -> np.ndarray:
    """(n_bins,) float16 metres: per bearing bin of width 2π/n_bins over [−π, π) in the sensor frame, the
    smallest range of the beams whose bearing falls in it: a return (finite, > 0, below the sensor's
    max range) counts with its range, a beam without one (inf or >= max range) with `no_return_m`
    (free at least that far; 0: no evidence); 0 where no beam counts (unknown)."""
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    a = frame.angle_min_rad + frame.angle_increment_rad * np.arange(len(r))
    ret = np.isfinite(r) & (r > 0.0) & (r < float(frame.max_range_m))
    far = ~ret & ~(r <= 0.0) & (no_return_m > 0)  # inf / max range (NaN never reaches here: Frame contract)
    r = np.where(ret, r, min(float(no_return_m), float(frame.max_range_m)))
    ok = ret | far
    prof = np.full(n_bins, np.inf)
    b = _bin(a[ok], n_bins)
    np.minimum.at(prof, b, r[ok])
    return np.where(np.isfinite(prof), prof, 0.0).astype(np.float16)


def _bin(angle_rad: np.ndarray, n_bins: int) -> np.ndarray:
    """Bin index (int64) of bearings (any real angle) among n_bins equal bins over [−π, π)."""
    u = np.mod(np.asarray(angle_rad, np.float64) + np.pi, 2.0 * np.pi) / (2.0 * np.pi)
    return np.minimum((u * n_bins).astype(np.int64), n_bins - 1)


def erode(profile: np.ndarray) -> np.ndarray:
    """(..., n) float64: the smallest known (> 0) range of each bin and its two circular neighbours
    along the last axis (one profile (n,) or rows of profiles (S, n)); 0 where all three are unknown."""
    p = np.asarray(profile, np.float64)
    q = np.where(p > 0, p, np.inf)
    m = np.minimum(np.minimum(q, np.roll(q, 1, axis=-1)), np.roll(q, -1, axis=-1))
    return np.where(np.isfinite(m), m, 0.0)


def violation_ratio(pts: np.ndarray, eroded: np.ndarray, margin_m: float, min_points: int = 10) -> float:
    """Fraction of pts (m, 2) metres, in a scan's sensor frame, that lie in that scan's observed free
    space: range < eroded profile (`erode`) of its bearing bin − margin_m, among the points whose bin is
    known; 0 when fewer than `min_points` are (no evidence either way)."""
    if len(pts) == 0:
        return 0.0
    n = len(eroded)
    rng = np.hypot(pts[:, 0], pts[:, 1])
    free = eroded[_bin(np.arctan2(pts[:, 1], pts[:, 0]), n)]
    known = free > 0
    cnt = int(known.sum())
    if cnt < min_points:
        return 0.0
    return float((known & (rng < free - margin_m)).sum() / cnt)


def freespace_violations(cur_pts: np.ndarray, cur_eroded: np.ndarray, tgt_pts: np.ndarray,
                         tgt_eroded: np.ndarray, pose: np.ndarray, margin_m: float) -> tuple[float, float]:
    """(current points in the stored scan's free space, stored points in the current scan's free space)
    ratios for pose (3,) x_m, y_m, theta_rad of the current sensor in the stored sensor frame
    (p_stored = R p_cur + t). cur_pts (m, 2), tgt_pts (k, 2) metres in their own sensor frames; the
    eroded profiles from `erode(polar_profile(...))`."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    R = np.array([[c, -s], [s, c]])
    t = np.asarray(pose[:2], np.float64)
    cur_in_tgt = cur_pts @ R.T + t
    tgt_in_cur = (tgt_pts - t) @ R
    return (violation_ratio(cur_in_tgt, tgt_eroded, margin_m),
            violation_ratio(tgt_in_cur, cur_eroded, margin_m))


def freespace_factor(v_cur: float, v_tgt: float, power: float) -> float:
    """Score factor (1 − max(v_cur, v_tgt))^power in [0, 1]."""
    return float(max(0.0, 1.0 - max(v_cur, v_tgt)) ** power)


def freespace_scored(score: float, cur_pts: np.ndarray | None, cur_eroded: np.ndarray | None,
                     tgt_pts: np.ndarray, tgt_profile: np.ndarray | None, pose: np.ndarray,
                     margin_m: float, power: float) -> float:
    """`score` × `freespace_factor` of the registration at `pose` (see `freespace_violations`), or
    `score` unchanged when the check is off (no current eroded profile), the stored frame has no
    profile, or the score is already 0. Used by the own verifier and the cross-vehicle one alike."""
    if cur_eroded is None or cur_pts is None or tgt_profile is None or score <= 0:
        return score
    v_cur, v_tgt = freespace_violations(cur_pts, cur_eroded, tgt_pts, erode(tgt_profile), pose, margin_m)
    return score * freespace_factor(v_cur, v_tgt, power)
