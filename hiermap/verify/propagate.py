"""Match propagation: candidates predicted by the last confident match (`hiermap.verify`; not in the
thesis).

Revisits are runs of frames, but the filter's and the global search's candidates come from
appearance alone, frame by frame. A confident match "frame t' is at T' in stored frame i'" and the
odometry from t' to the current frame t (accurate over a few frames) predict the current pose in
i''s frame: T_pred = T' ∘ (odom_t' ⁻¹ ∘ odom_t). The stored frames of i''s pass within
`propagate_chain_m` of travel nearest to T_pred (the box metric of `hiermap.verify.nearest`) are
registered as candidates too, with their ICP started at T_pred expressed in each one's frame.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hiermap.se2 import compose_one, relative, wrap_angle
from hiermap.verify.config import VerifyConfig
from hiermap.verify.nearest import chain_ranked
from hiermap.verify.register import initial_rotations
from hiermap.verify.store import ScanStore


class Anchor(NamedTuple):
    """The last confident match: stored index, T_matched_scan (3,), the frame's dead-reckoned pose
    (3,) and the verifier's step count when it was made."""

    index: int
    T: np.ndarray
    odom: np.ndarray
    step: int


def propagated_candidates(store: ScanStore, anchor: Anchor, odom_now: np.ndarray, post: dict[int, float],
                          cfg: VerifyConfig, max_travel_m: float, taken: list[int]
                          ) -> tuple[list[int], list[tuple[int, float]], list[np.ndarray]]:
    """Up to `cfg.propagate_frames` stored indices (not in `taken`, travel <= max_travel_m) nearest to
    the pose `anchor` predicts for the frame with dead-reckoned pose odom_now (3,); their (node,
    prior) with prior = max(post.get(node, 0), propagate_prior); and the predicted pose (3,) of the
    current sensor in each one's frame (the ICP start)."""
    T_pred = compose_one(anchor.T, relative(anchor.odom, odom_now))
    w, odom_w = store.odom_window(anchor.index, cfg.propagate_chain_m, max_travel_m)
    odom_anchor = store.odom_of(anchor.index)
    seen = set(taken)
    idx: list[int] = []
    owner: list[tuple[int, float]] = []
    init: list[np.ndarray] = []
    for i in chain_ranked(w, odom_w, odom_anchor, T_pred, cfg.nearest_radius_m, cfg.nearest_heading_rad,
                          cfg.propagate_frames + len(seen)):
        if i in seen:
            continue
        node = store.node_of(i)
        idx.append(i)
        owner.append((node, max(post.get(node, 0.0), cfg.propagate_prior)))
        init.append(relative(relative(odom_anchor, store.odom_of(i)), T_pred))
        if len(idx) >= cfg.propagate_frames:
            break
    return idx, owner, init


def predicted_starts(starts: np.ndarray | None, init: dict[int, np.ndarray], n_targets: int, cfg: VerifyConfig
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Coarse ICP starts (n_targets, s) radians and initial translations (n_targets, 2) metres: the
    given starts (None: `initial_rotations` from zero), except for the targets in `init` (position →
    predicted pose (3,)), which start at the predicted pose with rotations ± cfg.init_rotations_rad."""
    out = initial_rotations(np.zeros(n_targets), cfg) if starts is None else np.array(starts, np.float64)
    xy = np.zeros((n_targets, 2))
    for k, p in init.items():
        out[k] = wrap_angle(p[2] + np.asarray(cfg.init_rotations_rad, np.float64))
        xy[k] = p[:2]
    return out, xy
