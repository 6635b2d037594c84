"""Odometric checks of one registration (`hiermap.verify`; not in the thesis; docs/method-impl.md §5).

A registration says "the current sensor is at T = (x, y, θ) in stored frame i's sensor frame"; the
dead reckoning between the two frames says something too:

* **heading factor** (`heading_factor`, step 5): e = |wrap(θ_odom,cur − θ_odom,i − θ)|, accepted
  up to d = `heading_tol_rad` + `heading_drift_rad_per_m` × the odometric travel between them, factor
  exp(−((e − d)/`heading_decay_rad`)²) beyond; with heading-drift tracking (step 8,
  `hiermap.verify.drift`), where the model's d' = `drift_tol_rad` + `drift_sigmas` × its predicted
  std is below d, e is taken against the drift-corrected heading change and d = d';
* **position factor** (`position_factor`, step 8): the distance between T's translation and the
  drift-corrected dead-reckoned position of the current frame in frame i (`hiermap.verify.passes`),
  accepted up to `drift_pos_tol_m` + (`drift_pos_per_m` + `drift_pos_lever` × the predicted drift
  std) × the travel, factor exp(−(excess / `drift_pos_decay_m`)²) beyond;
* **fused heading** (`fused_heading`, opt-in `drift_box_reg_std_rad`): T's rotation replaced by the
  inverse-variance mean of it and the drift-corrected odometric heading change, for the box test.

`Query` carries what they read: the store, the config, the drift model and the current frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hiermap.se2 import wrap_angle
from hiermap.verify.config import VerifyConfig
from hiermap.verify.drift_branches import DriftHypotheses
from hiermap.verify.passes import CorrectedOdometry
from hiermap.verify.store import ScanStore


@dataclass(frozen=True)
class Query:
    """The frame being verified and what its registrations are checked against."""

    cfg: VerifyConfig
    store: ScanStore
    pose: np.ndarray  # (3,) its dead-reckoned pose (x_m, y_m, theta_rad), `Label.odom_pose`
    travel_m: float  # its odometric travel
    max_travel_m: float  # stored frames beyond this travel are inside the exclusion window
    profile: np.ndarray | None  # its polar profile (hiermap.verify.freespace), None: free space off
    chain: np.ndarray  # (3,) its local-chain pose (hiermap.verify.context)
    drift: DriftHypotheses | None = None  # heading-drift model (hiermap.verify.drift), None: off
    codom: CorrectedOdometry | None = None  # drift-corrected dead reckoning (hiermap.verify.passes)


def heading_factor(q: Query, i: int, theta_rad: float) -> tuple[float, float]:
    """(the heading factor of a registration rotating by theta_rad onto stored frame i, the same
    without drift tracking); see the module docstring."""
    cfg = q.cfg
    travel_m, heading = q.travel_m, float(q.pose[2])
    m = float(wrap_angle(heading - q.store.odom_heading_of(i) - theta_rad))
    e = abs(m)
    d = cfg.heading_tol_rad + cfg.heading_drift_rad_per_m * max(0.0, travel_m - q.store.travelled_m[i])
    raw = float(np.exp(-(max(0.0, e - d) / cfg.heading_decay_rad) ** 2))
    if q.drift is not None:
        mean, std = q.drift.predict(travel_m, np.array([q.store.travelled_m[i]]))
        d2 = cfg.drift_tol_rad + cfg.drift_sigmas * float(std[0])
        if d2 < d:
            e2 = abs(float(wrap_angle(m - float(mean[0]))))
            return float(np.exp(-(max(0.0, e2 - d2) / cfg.heading_decay_rad) ** 2)), raw
    return raw, raw


def fused_heading(q: Query, i: int, pose: np.ndarray) -> np.ndarray:
    """pose (3,) with its rotation replaced by the inverse-variance mean of the registration's
    (std drift_box_reg_std_rad) and the drift-corrected odometric heading change from stored frame
    i (std: the drift model's prediction), when the drift model is informative."""
    if q.drift is None or q.codom is None or not len(q.codom):
        return pose
    _, std = q.drift.predict(q.travel_m, np.array([q.store.travelled_m[i]]))
    sd = float(std[0])
    if sd >= q.cfg.drift_max_std_rad:
        return pose
    odo = float(q.codom.relative_pose(i, q.pose, q.travel_m, q.drift)[2])
    r = q.cfg.drift_box_reg_std_rad
    w = r * r / (r * r + sd * sd)  # weight of the odometric heading
    out = np.array(pose, np.float64)
    out[2] = float(wrap_angle(pose[2] + w * float(wrap_angle(odo - pose[2]))))
    return out


def position_tolerance_m(cfg: VerifyConfig, std_rad: float, gone_m: float) -> float:
    """The disagreement (m) accepted between a registration's translation and the drift-corrected dead
    reckoning over `gone_m` of travel at a predicted drift std `std_rad`: `drift_pos_tol_m` +
    (`drift_pos_per_m` + `drift_pos_lever` × std) × travel (the factor decays beyond it)."""
    return cfg.drift_pos_tol_m + (cfg.drift_pos_per_m + cfg.drift_pos_lever * std_rad) * gone_m


def position_factor(q: Query, i: int, pose: np.ndarray) -> float:
    """The position factor of a registration pose (3,) onto stored frame i (drift tracking on); see the
    module docstring."""
    cfg = q.cfg
    assert q.drift is not None and q.codom is not None
    gone = max(0.0, q.travel_m - q.store.travelled_m[i])
    _, std = q.drift.predict(q.travel_m, np.array([q.store.travelled_m[i]]))
    pred = q.codom.relative_pose(i, q.pose, q.travel_m, q.drift)
    e = float(np.hypot(pred[0] - pose[0], pred[1] - pose[1]))
    d = position_tolerance_m(cfg, float(std[0]), gone)
    return float(np.exp(-(max(0.0, e - d) / cfg.drift_pos_decay_m) ** 2))
