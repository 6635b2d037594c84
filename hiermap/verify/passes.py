"""Drift-corrected dead reckoning between passes (`hiermap.verify`; our addition, not in the thesis).

A verified registration says where the current sensor is in a stored frame j's sensor frame. The
odometry says the same thing once its heading drift is removed: integrating the odometric
increments from j to the current frame t with the headings θ_odom(s) − E(s) (E the drift estimate of
`hiermap.verify.drift.HeadingDrift`) gives a predicted relative position whose error, on the Intel
log with the true drift, is 1.2 m (median; 90 %: 1.9 m) for correct matches 60–120 m of travel
apart, against 24 m for the confident aliases (`docs/method-impl.md` §5): an alias of an identical
office 20 m away registers with a small offset, the corrected odometry puts the vehicle 20 m away.

`CorrectedOdometry` reads the stored frames' raw dead-reckoned poses and travels from the
`hiermap.verify.store.ScanStore` (their one owner) and keeps, per stored frame, its unwrapped
odometric heading and its corrected pose (positions integrated with the corrected headings, (n, 3));
`refresh(drift)` recomputes that trajectory (O(n), after each new drift measurement), `append` extends
it with the store's newest frame and the current drift estimate, and `relative_pose(j, odom_now,
travel_now)` is the corrected pose of the current frame in stored frame j's frame, O(1).
"""

from __future__ import annotations

import numpy as np

from hiermap.se2 import compose_one, relative, wrap_angle
from hiermap.verify.drift import HeadingDrift
from hiermap.verify.drift_branches import DriftHypotheses
from hiermap.verify.store import ScanStore

Drift = HeadingDrift | DriftHypotheses


class CorrectedOdometry:
    """Dead-reckoned trajectory of the stored frames (of `store`) with the heading drift estimate removed."""

    def __init__(self, store: ScanStore) -> None:
        self.store = store
        self._theta_u = np.zeros(64)  # unwrapped odometric heading, rad
        self._pc = np.zeros((64, 3))  # corrected (x_m, y_m, theta_rad), theta unwrapped
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def _corrected_step(self, k: int, odom: np.ndarray, theta_u: float, drift_rad: float) -> np.ndarray:
        """Corrected pose (3,) of a frame following stored frame k (raw pose odom, unwrapped heading
        theta_u, estimated drift drift_rad at its travel)."""
        x, y, _ = compose_one(self._pc[k], relative(self.store.odom_array()[k], odom))
        return np.array([x, y, theta_u - drift_rad])

    def _unwrapped(self, theta_rad: float) -> float:
        if self._n == 0:
            return float(theta_rad)
        k = self._n - 1
        return float(self._theta_u[k] + wrap_angle(theta_rad - self.store.odom_heading_of(k)))

    def append(self, drift: Drift | None) -> None:
        """Extend the trajectory with the store's next frame (after `ScanStore.add`) and the drift
        estimate now."""
        k = self._n
        if k >= len(self.store):
            raise IndexError(f"CorrectedOdometry.append: no stored frame {k} (store has {len(self.store)}); "
                             "add the frame to the ScanStore first")
        if k == len(self._pc):
            self._pc = np.concatenate([self._pc, np.zeros((k, 3))])
            self._theta_u = np.concatenate([self._theta_u, np.zeros(k)])
        odom = self.store.odom_array()[k]
        th_u = self._unwrapped(float(odom[2]))
        e = 0.0 if drift is None else float(drift.drift_at(np.array([self.store.travel_array()[k]]))[0])
        pc = np.array([odom[0], odom[1], th_u - e]) if k == 0 else self._corrected_step(k - 1, odom, th_u, e)
        self._theta_u[k], self._pc[k] = th_u, pc
        self._n += 1

    def refresh(self, drift: Drift) -> None:
        """Recompute the corrected trajectory of every stored frame with the current drift estimate."""
        if self._n:
            self._pc[: self._n] = self.trajectory(drift)

    def trajectory(self, drift: Drift) -> np.ndarray:
        """(n, 3) corrected poses of the n frames appended so far under the drift estimate `drift` (any
        model, e.g. a challenger of `hiermap.verify.drift_monitor`), without changing this object."""
        n = self._n
        if n == 0:
            return np.zeros((0, 3))
        odom = self.store.odom_array()[:n]
        th = self._theta_u[:n] - drift.drift_at(self.store.travel_array()[:n])
        inc = relative(odom[: n - 1], odom[1:n]) if n > 1 else np.zeros((0, 3))
        c, s = np.cos(th[:-1]), np.sin(th[:-1])
        pc = np.zeros((n, 3))
        pc[0, :2] = odom[0, :2]
        pc[1:, 0] = pc[0, 0] + np.cumsum(c * inc[:, 0] - s * inc[:, 1])
        pc[1:, 1] = pc[0, 1] + np.cumsum(s * inc[:, 0] + c * inc[:, 1])
        pc[:, 2] = th
        return pc

    def corrected_of(self, idx: np.ndarray) -> np.ndarray:
        """(w, 3) corrected poses (x_m, y_m, theta_rad, theta unwrapped) of the stored frames idx (w,)."""
        return self._pc[np.asarray(idx, np.int64)].copy()

    def relative_pose(self, j: int, odom_now: np.ndarray, travel_now_m: float, drift: Drift | None
                      ) -> np.ndarray:
        """Corrected pose (3,) of the current frame (raw pose odom_now (3,), travel m; not stored yet)
        in stored frame j's sensor frame (x_m, y_m, theta_rad)."""
        odom = np.asarray(odom_now, np.float64)
        e = 0.0 if drift is None else float(drift.drift_at(np.array([travel_now_m]))[0])
        cur = self._corrected_step(self._n - 1, odom, self._unwrapped(float(odom[2])), e)
        return relative(self._pc[j], cur)
