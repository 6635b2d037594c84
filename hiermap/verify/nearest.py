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

from hiermap.se2 import relative, wrap_angle  # the project's SE(2) algebra (⊕, ⊖, thesis eq 4.8-4.9)


def _box_ratio(rel: np.ndarray, T_j: np.ndarray, radius_m: float, heading_rad: float) -> np.ndarray:
    """(w,) max(distance / radius_m, |heading difference| / heading_rad) between the pose T_j (3,) and
    the frames at poses rel (w, 3), both in one frame: ≤ 1 when T_j is inside a frame's box."""
    d = np.hypot(T_j[0] - rel[:, 0], T_j[1] - rel[:, 1])
    return np.maximum(d / radius_m, np.abs(wrap_angle(T_j[2] - rel[:, 2])) / heading_rad)


def chain_ranked(idx_w: np.ndarray, odom_w: np.ndarray, odom_j: np.ndarray, T_j: np.ndarray,
                 radius_m: float, heading_rad: float, k: int) -> list[int]:
    """Up to k of idx_w (w,) (dead-reckoned poses odom_w (w, 3)) nearest to the pose T_j (3,) given in
    the frame with dead-reckoned pose odom_j (3,), by the box ratio of `nearest_in_chain`, nearest
    first (stable)."""
    if len(idx_w) == 0 or k <= 0:
        return []
    ratio = _box_ratio(relative(odom_j, odom_w), T_j, radius_m, heading_rad)
    return [int(idx_w[b]) for b in np.argsort(ratio, kind="stable")[:k]]


def nearest_in_chain(idx_w: np.ndarray, odom_w: np.ndarray, j: int, odom_j: np.ndarray, T_j: np.ndarray,
                     radius_m: float, heading_rad: float) -> tuple[int, np.ndarray, float]:
    """(stored index, pose of the current sensor in its frame (3,), box ratio) of the frame among
    idx_w (w,) with dead-reckoned poses odom_w (w, 3) nearest to the current pose T_j (3,) given in
    stored frame j's sensor frame (odom_j (3,): j's dead-reckoned pose); ratio = max(distance /
    radius_m, |heading difference| / heading_rad), ≤ 1 inside the box. Ties keep the lowest ratio's
    first index; j itself wins when it is as near as any (and is the answer when idx_w is empty)."""
    T_j = np.asarray(T_j, np.float64)
    own = float(_box_ratio(np.zeros((1, 3)), T_j, radius_m, heading_rad)[0])
    if len(idx_w) == 0:
        return int(j), T_j.copy(), own
    rel = relative(odom_j, odom_w)
    ratio = _box_ratio(rel, T_j, radius_m, heading_rad)
    b = int(np.argmin(ratio))
    if not ratio[b] < own:
        return int(j), T_j.copy(), own
    return int(idx_w[b]), relative(rel[b], T_j), float(ratio[b])
