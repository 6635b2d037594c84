"""SE(2) pose algebra of the whole project: the operators ⊕ and ⊖ of thesis §4.2.1 (eq 4.8–4.9).

One home for it: the metric layer (segmentation), the LCAI chain, the verify stage, the importers
and the evaluation all use these functions, so a pose means the same thing everywhere.

A pose is `(x_m, y_m, theta_rad)` (x east, y north, theta CCW from +x; the thesis's (n, e, τ) in
this project's axis order). Every function is vectorized over leading dimensions: arrays of shape
(..., 3) broadcast against each other.

* `compose(a, b)` = a ⊕ b: the pose b (expressed in a's frame) taken to a's parent frame.
* `inverse(a)`    = ⊖a.
* `relative(a, b)` = ⊖a ⊕ b: pose of b in a's frame (eq 4.9).
* `chain(L0, rel)` = L(0) ⊕ x(1) ⊕ … ⊕ x(s) for every s (eq 4.8), vectorized over a population.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(theta_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(theta_rad) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊕ b for poses (..., 3) -> (..., 3)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    th = wrap_angle(a[..., 2] + b[..., 2])
    return np.stack(np.broadcast_arrays(x, y, th), axis=-1)


def compose_one(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`compose(a, b)` for one pose a (3,) and one increment b (3,), bit for bit (the same float64
    operations in the same order, on scalars): ~5x cheaper than the vectorized form on a per-frame
    path such as the lcai service's odometry chain (tested against it)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    th = (a[2] + b[2] + np.pi) % (2.0 * np.pi) - np.pi
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], th])


def inverse(a: np.ndarray) -> np.ndarray:
    """⊖a for poses (..., 3) -> (..., 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """⊖a ⊕ b (eq 4.9): pose of b in the frame of a, shapes (..., 3)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    x = c * dx + s * dy
    y = -s * dx + c * dy
    return np.stack(np.broadcast_arrays(x, y, wrap_angle(b[..., 2] - a[..., 2])), axis=-1)


def chain(L0: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Absolute poses L(0..n-1) from L(0) (..., 3) and x(1..n-1) (..., n-1, 3) -> (..., n, 3).

    Vectorized: the heading is a cumulative sum and each translation is rotated by the heading of
    the previous origin, so a whole GA population is chained in one pass (no Python loop over s).
    """
    L0 = np.asarray(L0, dtype=float)
    rel = np.asarray(rel, dtype=float)
    th_all = L0[..., None, 2] + np.concatenate(
        [np.zeros(rel.shape[:-2] + (1,)), np.cumsum(rel[..., 2], axis=-1)], axis=-1
    )
    th_prev = th_all[..., :-1]
    c, s = np.cos(th_prev), np.sin(th_prev)
    dx = c * rel[..., 0] - s * rel[..., 1]
    dy = s * rel[..., 0] + c * rel[..., 1]
    zero = np.zeros(rel.shape[:-2] + (1,))
    x = L0[..., None, 0] + np.concatenate([zero, np.cumsum(dx, axis=-1)], axis=-1)
    y = L0[..., None, 1] + np.concatenate([zero, np.cumsum(dy, axis=-1)], axis=-1)
    return np.stack([x, y, wrap_angle(th_all)], axis=-1)


def unchain(poses: np.ndarray) -> np.ndarray:
    """Relative transforms x(s) = ⊖L(s-1) ⊕ L(s) from absolute poses (..., n, 3) -> (..., n-1, 3)."""
    poses = np.asarray(poses, dtype=float)
    return relative(poses[..., :-1, :], poses[..., 1:, :])


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (..., k, 2) in a local frame to the parent frame of pose (..., 3) -> (..., k, 2)."""
    pose = np.asarray(pose, dtype=float)
    c = np.cos(pose[..., 2])[..., None]
    s = np.sin(pose[..., 2])[..., None]
    x = pose[..., 0][..., None] + c * pts[..., 0] - s * pts[..., 1]
    y = pose[..., 1][..., None] + s * pts[..., 0] + c * pts[..., 1]
    return np.stack([x, y], axis=-1)


def dead_reckon(deltas: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Integrate body-frame increments (n, 3) (the `Frame.odom_delta` convention) from `start` (3,)
    (default the origin): poses (n, 3). Row 0 is `start ⊕ deltas[0]`; with the Frame convention
    (first delta zero) it is `start`."""
    pose = np.zeros(3) if start is None else np.asarray(start, np.float64)
    out = np.empty((len(deltas), 3), np.float64)
    for i, d in enumerate(np.asarray(deltas, np.float64)):
        pose = compose_one(pose, d)
        out[i] = pose
    return out
