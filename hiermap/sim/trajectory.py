"""Vehicle motion along a route centreline: smooth path, speed profile, frames at a fixed rate.

* The centreline is resampled every 0.25 m and split at cusps (route reversals, e.g. a shortest
  path tour that turns back): the tracked vehicle of thesis §3.6.1 turns in place there
  (`pivot_rate_dps`), so heading stays continuous and the position does not jump.
* Each piece is smoothed with a Gaussian of `turn_smoothing_m` (rounded junction turns), given a
  slowly varying lateral offset (wander across the track; it differs on every pass so revisits are
  never exact replays) and a speed profile `min(v_nom (1 + variation), sqrt(a_lat / |kappa|))`
  with acceleration limits (forward/backward pass), starting and ending at rest.
* Frames are sampled at `rate_hz`; heading gets a small Ornstein-Uhlenbeck wobble (uneven ground),
  pitch and roll (for the laser's ground returns) are OU processes too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d, minimum_filter1d

from hiermap.errors import ConfigError
from hiermap.sim.config import MotionConfig
from hiermap.sim.world import resample_polyline

_DS_M = 0.25
_CUSP_RAD = 2.0


@dataclass(frozen=True)
class Trajectory:
    """stamps_s (N,), poses (N, 3) world x_m, y_m, theta_rad, pitch/roll (N,) rad, travelled_m (N,)."""

    stamps_s: np.ndarray
    poses: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    travelled_m: np.ndarray


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, wavelengths: tuple[float, float], n: int = 4):
    """Zero-mean unit-variance smooth function of s (sum of random sines)."""
    lam = rng.uniform(*wavelengths, n)
    ph = rng.uniform(0.0, 2 * math.pi, n)
    return np.sqrt(2.0 / n) * np.sum(np.sin(2 * math.pi * s[:, None] / lam + ph), axis=1)


def _ou(rng: np.random.Generator, n: int, dt: float, tau: float, std: float) -> np.ndarray:
    a = math.exp(-dt / tau)
    e = rng.normal(0.0, std, n)
    out = np.empty(n)
    out[0] = e[0]
    for i in range(1, n):
        out[i] = a * out[i - 1] + math.sqrt(1.0 - a * a) * e[i]
    return out


def _split_cusps(p: np.ndarray) -> list[np.ndarray]:
    """Cut the (n, 2) path where it turns by more than _CUSP_RAD within +-1 m (reversals, very
    sharp junction turns): the vehicle turns in place there instead of drawing a tiny loop."""
    k = 4  # samples = 1 m
    cuts = [0]
    if len(p) > 2 * k:
        i = np.arange(k, len(p) - k)
        a, b = p[i] - p[i - k], p[i + k] - p[i]
        turn = np.abs((np.arctan2(b[:, 1], b[:, 0]) - np.arctan2(a[:, 1], a[:, 0]) + math.pi) % (2 * math.pi)
                      - math.pi)
        cand = np.nonzero(turn > _CUSP_RAD)[0]
        for group in np.split(cand, np.nonzero(np.diff(cand) > 1)[0] + 1) if len(cand) else []:
            centre = 0.5 * (group[0] + group[-1])
            best = group[np.argmax(turn[group] - 1e-6 * np.abs(group - centre))]
            if i[best] - cuts[-1] >= 2:
                cuts.append(int(i[best]))
    cuts.append(len(p) - 1)
    pieces = [p[a : b + 1] for a, b in zip(cuts[:-1], cuts[1:], strict=False)]
    return [q for q in pieces if len(q) >= 5]  # drop stubs shorter than ~1 m


def _speed_profile(cfg: MotionConfig, kappa: np.ndarray, v_target: np.ndarray) -> np.ndarray:
    v = np.minimum(v_target, np.sqrt(cfg.max_lateral_accel_mps2 / np.maximum(np.abs(kappa), 1e-6)))
    v[0] = v[-1] = 0.0
    step = 2.0 * cfg.accel_mps2 * _DS_M
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + step))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + step))
    return v


def drive(
    centreline: np.ndarray,
    cfg: MotionConfig,
    rng: np.random.Generator,
    lateral_limit_m: float,
    length_m: float | None = None,
    n_frames: int | None = None,
) -> Trajectory:
    """Drive the (P, 2) centreline; stop after `n_frames` frames or `length_m` metres (or at its end)."""
    p = resample_polyline(centreline, _DS_M)
    pieces = _split_cusps(p) if len(p) >= 3 else []
    if not pieces:
        raise ConfigError(f"route is too short to drive ({len(p)} points): raise length_m")
    ts, xs, ys, ths, ss = [], [], [], [], []
    t0 = s0 = 0.0
    th_prev: float | None = None
    end_prev: np.ndarray | None = None
    for q in pieces:
        sig = cfg.turn_smoothing_m / _DS_M
        q = np.column_stack([gaussian_filter1d(q[:, i], sig, mode="nearest") for i in (0, 1)]) if sig else q
        s = s0 + _DS_M * np.arange(len(q))
        if end_prev is not None:  # start exactly where the previous piece stopped (no jump at a pivot)
            q = q + (end_prev - q[0]) * np.exp(-(s - s0) / 5.0)[:, None]
        d = np.gradient(q, axis=0)
        th = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        off = np.clip(cfg.lateral_offset_std_m * _smooth_noise(rng, s, (40.0, 200.0)), -lateral_limit_m,
                      lateral_limit_m)
        off *= np.clip(np.minimum(s - s0, s[-1] - s) / 5.0, 0.0, 1.0)  # none at piece ends (pivots)
        # never wander more than half the turn radius: an offset curve inside a tight turn would cusp
        radius = 1.0 / np.maximum(np.abs(np.gradient(th) / _DS_M), 1e-6)
        lim = gaussian_filter1d(minimum_filter1d(0.5 * radius, int(8.0 / _DS_M)), 1.0 / _DS_M, mode="nearest")
        off = np.clip(off, -lim, lim)
        q = q + off[:, None] * np.column_stack([-np.sin(th), np.cos(th)])
        d = np.gradient(q, axis=0)
        th = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        seg = np.hypot(*np.diff(q, axis=0).T)
        s = s0 + np.concatenate([[0.0], np.cumsum(seg)])
        kappa = np.gradient(th) / np.maximum(np.gradient(s), 1e-6)
        vary = np.clip(_smooth_noise(rng, s, (30.0, 120.0)), -2.0, 2.0)
        v = _speed_profile(cfg, kappa, cfg.speed_mps * (1.0 + cfg.speed_variation * vary))
        dt = 2.0 * seg / np.maximum(v[1:] + v[:-1], 1e-6)
        if th_prev is not None:  # turn in place from the previous heading to this piece's heading
            delta = (th[0] - th_prev + math.pi) % (2 * math.pi) - math.pi
            th = th - th[0] + th_prev + delta
            n_piv = max(int(abs(delta) / math.radians(cfg.pivot_rate_dps) / 0.05), 1)
            f = np.arange(1, n_piv + 1) / n_piv
            ts.append(t0 + f * n_piv * 0.05)
            xs.append(np.full(n_piv, q[0, 0]))
            ys.append(np.full(n_piv, q[0, 1]))
            ths.append(th_prev + f * delta)
            ss.append(np.full(n_piv, s0))
            t0 = ts[-1][-1] + 0.05
        t = t0 + np.concatenate([[0.0], np.cumsum(dt)])
        ts.append(t), xs.append(q[:, 0]), ys.append(q[:, 1]), ths.append(th), ss.append(s)
        t0, s0, th_prev, end_prev = float(t[-1]), float(s[-1]), float(th[-1]), q[-1].copy()
    t_d, x_d, y_d = np.concatenate(ts), np.concatenate(xs), np.concatenate(ys)
    th_d, s_d = np.concatenate(ths), np.concatenate(ss)
    dt_f = 1.0 / cfg.rate_hz
    stamps = np.arange(0.0, t_d[-1], dt_f)
    trav = np.interp(stamps, t_d, s_d)
    if n_frames is not None:
        if len(stamps) < n_frames:
            raise ConfigError(f"route gives only {len(stamps)} frames < n_frames={n_frames}")
        stamps, trav = stamps[:n_frames], trav[:n_frames]
    elif length_m is not None:
        keep = trav <= length_m
        stamps, trav = stamps[keep], trav[keep]
    n = len(stamps)
    wobble = _ou(rng, n, dt_f, 2.0, math.radians(cfg.yaw_wobble_std_deg))
    poses = np.column_stack([np.interp(stamps, t_d, x_d), np.interp(stamps, t_d, y_d),
                             np.interp(stamps, t_d, th_d) + wobble])
    poses[:, 2] = (poses[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return Trajectory(stamps, poses, np.zeros(n), np.zeros(n), trav)


def with_attitude(traj: Trajectory, rng: np.random.Generator, rate_hz: float, std_deg: float) -> Trajectory:
    """Add OU pitch and roll (rad) for the laser's ground-return model."""
    n = len(traj.stamps_s)
    std = math.radians(std_deg)
    pitch = _ou(rng, n, 1.0 / rate_hz, 1.0, std) if std > 0 else np.zeros(n)
    roll = _ou(rng, n, 1.0 / rate_hz, 1.0, std) if std > 0 else np.zeros(n)
    return Trajectory(traj.stamps_s, traj.poses, pitch, roll, traj.travelled_m)
