"""Speedometer + compass odometry with noise and drift (thesis §3.6.1).

The tracked test vehicle had no usable wheel odometry; translation came from a speedometer and
steering from a compass, "their error will accumulate over time" (§3.6.1). Model per frame k:
* distance `d_k = max(0, |p_k - p_{k-1}| (1 + scale) + N(0, (sigma_v dt)^2))`, 0 at standstill,
  with one speed scale error per run;
* compass `c_k = theta_k + b_k + N(0, sigma_c^2)`, bias `b_k` a random walk (drift);
* `odom_delta_k = (d_k cos(dc/2), d_k sin(dc/2), dc)` with `dc = wrap(c_k - c_{k-1})`: the motion
  along the mean measured heading, expressed in the previous (measured) body frame. Frame 0: zeros.
"""

from __future__ import annotations

import math

import numpy as np

from hiermap.sim.config import OdometryConfig


def odometry_deltas(
    poses: np.ndarray, dt_s: float, cfg: OdometryConfig, rng: np.random.Generator
) -> np.ndarray:
    """poses (N, 3) ground truth world poses -> (N, 3) odom deltas (dx_m, dy_m, dtheta_rad)."""
    n = len(poses)
    out = np.zeros((n, 3))
    if n < 2:
        return out
    scale = 1.0 + rng.normal(0.0, cfg.speed_scale_std)
    d_true = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    d = d_true * scale + rng.normal(0.0, cfg.speed_noise_std_mps * dt_s, n - 1)
    d = np.where(d_true < 1e-6, 0.0, np.maximum(d, 0.0))
    bias = np.cumsum(rng.normal(0.0, math.radians(cfg.compass_bias_walk_deg_per_sqrt_s) * math.sqrt(dt_s), n))
    compass = poses[:, 2] + bias + rng.normal(0.0, math.radians(cfg.compass_noise_std_deg), n)
    dc = (np.diff(compass) + math.pi) % (2 * math.pi) - math.pi
    out[1:, 0] = d * np.cos(dc / 2)
    out[1:, 1] = d * np.sin(dc / 2)
    out[1:, 2] = dc
    return out


def dead_reckon(deltas: np.ndarray, start_pose: np.ndarray) -> np.ndarray:
    """Integrate (N, 3) odom deltas from `start_pose` (3,) -> (N, 3) poses (frame 0 = start_pose)."""
    out = np.zeros((len(deltas), 3))
    x, y, th = (float(v) for v in start_pose)
    for i, (dx, dy, dth) in enumerate(deltas):
        if i > 0:
            c, s = math.cos(th), math.sin(th)
            x, y, th = x + c * dx - s * dy, y + s * dx + c * dy, th + dth
        out[i] = (x, y, th)
    out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return out
