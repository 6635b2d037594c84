"""Vectorized 2D laser ray casting against circles and segments, with a SICK-like noise model.

Per scan: (1) culling: k-d trees over trunk centres and segment midpoints return only the targets
within max range; (2) angular culling: each target covers a small interval of beam bearings
(a trunk of radius r at distance d spans +-asin(r/d); a segment spans the angle between its end
points), so ray/target tests are made only for (beam, target) pairs inside that interval, generated
with `np.repeat`; (3) the nearest hit per beam is kept with `np.minimum.at` (occlusion).
Noise (thesis §3.6.1 used a SICK LMS): Gaussian range noise, dropouts reported as max range,
rare spurious returns uniform in range, no hit = max range; plus ground returns when the vehicle
pitches/rolls on uneven ground (the thesis notes beams reflected by the ground, §3.6.2, Fig 3.14).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from hiermap.sim.config import LaserConfig
from hiermap.sim.world import World

_TWO_PI = 2.0 * math.pi


class RayCaster:
    """Noise-free ranges of one scan: `cast(pose) -> (n_beams,) float64` metres (inf where no hit)."""

    def __init__(self, world: World, cfg: LaserConfig) -> None:
        self.cfg = cfg
        self.circles = np.asarray(world.circles, np.float64).reshape(-1, 3)
        self.segments = np.asarray(world.segments, np.float64).reshape(-1, 4)
        self._ctree = cKDTree(self.circles[:, :2]) if len(self.circles) else None
        self._c_reach = cfg.max_range_m + (float(self.circles[:, 2].max()) if len(self.circles) else 0.0)
        if len(self.segments):
            mid = 0.5 * (self.segments[:, :2] + self.segments[:, 2:])
            half = 0.5 * np.hypot(*(self.segments[:, 2:] - self.segments[:, :2]).T)
            self._stree = cKDTree(mid)
            self._s_reach = cfg.max_range_m + float(half.max())
        else:
            self._stree = None
        self.rel_angles = cfg.angle_min_rad + cfg.angle_increment_rad * np.arange(cfg.n_beams)

    def _beam_range(self, bearing_lo: np.ndarray, bearing_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Targets' bearing intervals (body frame, rad) -> (target index, beam index) pairs."""
        cfg = self.cfg
        idx_all, beam_all = [], []
        for shift in (-_TWO_PI, 0.0, _TWO_PI):
            lo = np.ceil((bearing_lo + shift - cfg.angle_min_rad) / cfg.angle_increment_rad).astype(np.int64)
            hi = np.floor((bearing_hi + shift - cfg.angle_min_rad) / cfg.angle_increment_rad).astype(np.int64)
            lo = np.maximum(lo, 0)
            hi = np.minimum(hi, cfg.n_beams - 1)
            cnt = np.maximum(hi - lo + 1, 0)
            total = int(cnt.sum())
            if total == 0:
                continue
            idx = np.repeat(np.arange(len(lo)), cnt)
            start = np.cumsum(cnt) - cnt
            beam = lo[idx] + (np.arange(total) - start[idx])
            idx_all.append(idx)
            beam_all.append(beam)
        if not idx_all:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(idx_all), np.concatenate(beam_all)

    def cast(self, pose: np.ndarray) -> np.ndarray:
        """pose (3,) world `x_m, y_m, theta_rad` of the scanner -> (n_beams,) ranges, inf = no hit."""
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        out = np.full(self.cfg.n_beams, np.inf)
        if self._ctree is not None:
            sel = np.asarray(self._ctree.query_ball_point((x, y), self._c_reach), np.int64)
            if len(sel):
                self._cast_circles(out, x, y, th, self.circles[sel])
        if self._stree is not None:
            sel = np.asarray(self._stree.query_ball_point((x, y), self._s_reach), np.int64)
            if len(sel):
                self._cast_segments(out, x, y, th, self.segments[sel])
        return out

    def _dirs(self, th: float, beam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = th + self.rel_angles[beam]
        return np.cos(a), np.sin(a)

    def _cast_circles(self, out: np.ndarray, x: float, y: float, th: float, c: np.ndarray) -> None:
        rx, ry, r = c[:, 0] - x, c[:, 1] - y, c[:, 2]
        d = np.hypot(rx, ry)
        ok = d > r  # a scanner inside a trunk sees nothing of it
        rx, ry, r, d = rx[ok], ry[ok], r[ok], d[ok]
        bearing = np.arctan2(ry, rx) - th
        bearing = (bearing + math.pi) % _TWO_PI - math.pi
        half = np.arcsin(np.minimum(r / d, 1.0))
        idx, beam = self._beam_range(bearing - half, bearing + half)
        if len(idx) == 0:
            return
        ux, uy = self._dirs(th, beam)
        b = rx[idx] * ux + ry[idx] * uy
        disc = b * b - (d[idx] ** 2 - r[idx] ** 2)
        hit = disc >= 0.0
        t = b[hit] - np.sqrt(disc[hit])
        pos = t > 0.0
        np.minimum.at(out, beam[hit][pos], t[pos])

    def _cast_segments(self, out: np.ndarray, x: float, y: float, th: float, s: np.ndarray) -> None:
        ax, ay, bx, by = s[:, 0] - x, s[:, 1] - y, s[:, 2] - x, s[:, 3] - y
        b1 = (np.arctan2(ay, ax) - th + math.pi) % _TWO_PI - math.pi
        diff = (np.arctan2(by, bx) - np.arctan2(ay, ax) + math.pi) % _TWO_PI - math.pi
        start = np.where(diff >= 0.0, b1, b1 + diff)
        idx, beam = self._beam_range(start, start + np.abs(diff))
        if len(idx) == 0:
            return
        ux, uy = self._dirs(th, beam)
        ex, ey = bx[idx] - ax[idx], by[idx] - ay[idx]
        den = ux * ey - uy * ex
        good = np.abs(den) > 1e-12
        den = np.where(good, den, 1.0)
        t = (ax[idx] * ey - ay[idx] * ex) / den
        u = (ax[idx] * uy - ay[idx] * ux) / den
        hit = good & (t > 0.0) & (u >= 0.0) & (u <= 1.0)
        np.minimum.at(out, beam[hit], t[hit])


class LaserNoise:
    """Turns exact ranges into what the scanner reports (float32, max range where nothing came back)."""

    def __init__(self, cfg: LaserConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self._bearings = cfg.angle_min_rad + cfg.angle_increment_rad * np.arange(cfg.n_beams)

    def apply(self, exact_m: np.ndarray, pitch_rad: float, roll_rad: float) -> np.ndarray:
        """exact_m (n,) metres (inf = no hit); pitch>0 = nose down -> (n,) float32 reported ranges."""
        cfg, n = self.cfg, self.cfg.n_beams
        r = np.array(exact_m, np.float64)
        tilt = pitch_rad * np.cos(self._bearings) - roll_rad * np.sin(self._bearings)
        down = tilt > 1e-4
        ground = np.full(n, np.inf)
        ground[down] = cfg.sensor_height_m / np.tan(tilt[down])
        r = np.minimum(r, ground)
        r = r + self.rng.normal(0.0, cfg.range_noise_std_m, n)
        u = self.rng.uniform(0.0, 1.0, n)
        spurious = self.rng.uniform(0.0, cfg.max_range_m, n)
        r = np.where(u < cfg.spurious_prob, spurious, r)
        r = np.where((u >= cfg.spurious_prob) & (u < cfg.spurious_prob + cfg.dropout_prob), np.inf, r)
        r = np.where(np.isfinite(r) & (r < cfg.max_range_m), np.maximum(r, 0.0), cfg.max_range_m)
        return r.astype(np.float32)
