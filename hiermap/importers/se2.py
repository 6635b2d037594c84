"""SE(2) pose arithmetic used to turn logged poses into odometry increments.

Poses are `(x_m, y_m, theta_rad)` with theta counter-clockwise from +x. `relative_pose(a, b)` is
`a^-1 ⊕ b`: pose b expressed in the body frame of pose a, which is exactly the
`Frame.odom_delta` convention (motion since the previous frame, in the previous body frame; the
inputs `v_t` and `theta_t` of thesis §3.3.1 follow from it). `compose` is its inverse, so
`dead_reckon` of the increments rebuilds the trajectory.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_rad(theta_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (theta_rad + math.pi) % (2.0 * math.pi) - math.pi


def relative_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`a^-1 ⊕ b` for poses a, b of shape (3,): b in a's body frame, (3,) float64."""
    dx = float(b[0]) - float(a[0])
    dy = float(b[1]) - float(a[1])
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_rad(float(b[2]) - float(a[2]))], np.float64)


def compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """`a ⊕ d`: apply the body-frame increment d (3,) to pose a (3,); returns (3,) float64."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array(
        [
            float(a[0]) + c * float(d[0]) - s * float(d[1]),
            float(a[1]) + s * float(d[0]) + c * float(d[1]),
            wrap_rad(float(a[2]) + float(d[2])),
        ],
        np.float64,
    )


def dead_reckon(deltas: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Integrate increments (n, 3) from `start` (3,) (default the origin): poses (n, 3).

    Row 0 is `start ⊕ deltas[0]`; with the Frame convention (first delta zero) it is `start`.
    """
    pose = np.zeros(3) if start is None else np.asarray(start, np.float64)
    out = np.empty((len(deltas), 3), np.float64)
    for i, d in enumerate(np.asarray(deltas, np.float64)):
        pose = compose(pose, d)
        out[i] = pose
    return out
