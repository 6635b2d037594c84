"""The stored frame nearest to the verified pose, along the odometric chain (`hiermap.verify`; not in
the thesis).

A registration says "the current sensor is at T in stored frame j's sensor frame". Frame j is the
one that registered best, not necessarily the one nearest to where the vehicle is: a scan 3 m ahead
of j often registers best to j (it sees more of j's structure), and j's node may hold no frame
within the protocol's radius of the current pose while the next node does. Over the few metres of
one pass the dead-reckoned poses are accurate, so the relative pose of a neighbour i of j is
inv(odom_j) ∘ odom_i, and the current sensor is at inv(odom_j ∘⁻¹ odom_i) ∘ T in i's frame.
`nearest_in_chain` picks, among the stored frames within `chain_m` of travel of j, the one whose pose
is nearest to the current one in the box metric max(d / radius_m, |Δθ| / heading_rad) (the current
pose lies inside the box of a frame when its offset is within radius_m and heading_rad of it; the
smallest such ratio is the frame most surely inside), and returns it with T composed into its frame.
"""

from __future__ import annotations

import numpy as np


def wrap(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [−π, π), radians (same shape)."""
    return (np.asarray(a, np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def relative_poses(odom_j: np.ndarray, odom_w: np.ndarray) -> np.ndarray:
    """(w, 3) poses of frames with dead-reckoned poses odom_w (w, 3) in the sensor frame of the frame
    with pose odom_j (3,): (x_m, y_m, theta_rad) each."""
    c, s = np.cos(odom_j[2]), np.sin(odom_j[2])
    d = odom_w[:, :2] - odom_j[:2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                            wrap(odom_w[:, 2] - odom_j[2])])


def pose_in(rel_i: np.ndarray, T_j: np.ndarray) -> np.ndarray:
    """(3,) pose T_j (3,) given in frame j, expressed in frame i whose pose in frame j is rel_i (3,)."""
    c, s = np.cos(rel_i[2]), np.sin(rel_i[2])
    dx, dy = T_j[0] - rel_i[0], T_j[1] - rel_i[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap(T_j[2] - rel_i[2]))])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3,) pose a ∘ b: b (3,) given in the frame whose pose is a (3,), expressed in a's parent frame."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap(a[2] + b[2]))])


def chain_ranked(idx_w: np.ndarray, odom_w: np.ndarray, odom_j: np.ndarray, T_j: np.ndarray,
                 radius_m: float, heading_rad: float, k: int) -> list[int]:
    """Up to k of idx_w (w,) (dead-reckoned poses odom_w (w, 3)) nearest to the pose T_j (3,) given in
    the frame with dead-reckoned pose odom_j (3,), by the box ratio of `nearest_in_chain`, nearest
    first (stable)."""
    if len(idx_w) == 0 or k <= 0:
        return []
    rel = relative_poses(np.asarray(odom_j, np.float64), np.asarray(odom_w, np.float64))
    d = np.hypot(T_j[0] - rel[:, 0], T_j[1] - rel[:, 1])
    ratio = np.maximum(d / radius_m, np.abs(wrap(T_j[2] - rel[:, 2])) / heading_rad)
    return [int(idx_w[b]) for b in np.argsort(ratio, kind="stable")[:k]]


def nearest_in_chain(idx_w: np.ndarray, odom_w: np.ndarray, j: int, odom_j: np.ndarray, T_j: np.ndarray,
                     radius_m: float, heading_rad: float) -> tuple[int, np.ndarray, float]:
    """(stored index, pose of the current sensor in its frame (3,), box ratio) of the frame among
    idx_w (w,) with dead-reckoned poses odom_w (w, 3) nearest to the current pose T_j (3,) given in
    stored frame j's sensor frame (odom_j (3,): j's dead-reckoned pose); ratio = max(distance /
    radius_m, |heading difference| / heading_rad), ≤ 1 inside the box. Ties keep the lowest ratio's
    first index; j itself wins when it is as near as any (and is the answer when idx_w is empty)."""
    T_j = np.asarray(T_j, np.float64)
    own = max(float(np.hypot(T_j[0], T_j[1])) / radius_m, abs(float(wrap(T_j[2]))) / heading_rad)
    if len(idx_w) == 0:
        return int(j), T_j.copy(), own
    rel = relative_poses(np.asarray(odom_j, np.float64), np.asarray(odom_w, np.float64))
    d = np.hypot(T_j[0] - rel[:, 0], T_j[1] - rel[:, 1])
    ratio = np.maximum(d / radius_m, np.abs(wrap(T_j[2] - rel[:, 2])) / heading_rad)
    b = int(np.argmin(ratio))
    if not ratio[b] < own:
        return int(j), T_j.copy(), own
    return int(idx_w[b]), pose_in(rel[b], T_j), float(ratio[b])
