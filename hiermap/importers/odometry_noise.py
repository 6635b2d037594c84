"""Synthetic raw odometry for logs that only carry corrected poses (seeded, documented noise).

Some corrected logs have no usable odometry (Radish orebro: one ODOM line per scan, the reset).
To still feed the method a drifting dead-reckoning stream, each corrected increment
`(dx, dy, dθ)` (previous body frame, as `Frame.odom_delta`) with length `d = hypot(dx, dy)` becomes

* translation scaled by `1 + N(0, dist_sigma_frac²)` and a sideways slip `N(0, (lateral_sigma_frac·d)²)`,
* `dθ + N(0, (dtheta_sigma_rad + dtheta_sigma_frac·|dθ|)²) + heading_bias_rad_per_m · d`.

The defaults sit in the range measured on the Radish logs whose raw odometry is good (per key-frame
step, against the corrected poses: scale spread 2.5–10 %, sideways error σ 1.6–8 cm on ~1 m steps,
heading error σ 0.007–0.13 rad, heading drift 0–0.06 rad/m; see docs/importers.md). The same seed
and inputs always give the same output (numpy `default_rng(seed)`).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class OdomNoise(BaseModel):
    """Noise model of synthesized odometry (per scan-to-scan step)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    dist_sigma_frac: float = Field(0.05, ge=0.0, description="σ of the travelled-distance scale error")
    lateral_sigma_frac: float = Field(0.02, ge=0.0, description="σ of sideways slip, fraction of distance")
    dtheta_sigma_rad: float = Field(0.01, ge=0.0, description="σ of the heading error per step, rad")
    dtheta_sigma_frac: float = Field(0.05, ge=0.0, description="extra heading σ per rad turned")
    heading_bias_rad_per_m: float = Field(0.005, description="systematic heading drift, rad per metre")


def add_odometry_noise(deltas: np.ndarray, noise: OdomNoise, seed: int) -> np.ndarray:
    """Noisy copy of body-frame increments `deltas` (n, 3) [m, m, rad]; row 0 (stream start) stays.

    Returns (n, 3) float64. Deterministic for a given (deltas, noise, seed).
    """
    deltas = np.asarray(deltas, np.float64)
    if deltas.ndim != 2 or deltas.shape[1] != 3:
        raise ValueError(f"deltas must have shape (n, 3), got {deltas.shape}")
    rng = np.random.default_rng(seed)
    n = len(deltas)
    scale = 1.0 + noise.dist_sigma_frac * rng.standard_normal(n)
    slip = noise.lateral_sigma_frac * rng.standard_normal(n)
    turn = rng.standard_normal(n)
    dist = np.hypot(deltas[:, 0], deltas[:, 1])
    out = deltas.copy()
    out[:, 0] = deltas[:, 0] * scale
    out[:, 1] = deltas[:, 1] * scale + slip * dist
    sigma_theta = noise.dtheta_sigma_rad + noise.dtheta_sigma_frac * np.abs(deltas[:, 2])
    out[:, 2] = deltas[:, 2] + sigma_theta * turn + noise.heading_bias_rad_per_m * dist
    out[:, 2] = (out[:, 2] + np.pi) % (2.0 * np.pi) - np.pi
    if n:
        out[0] = deltas[0]
    return out
