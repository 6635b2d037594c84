"""Wire messages of the per-frame input and its segmentation (thesis §3.3): Frame, Label."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from hiermap import types as core
from schemas.base import WireMessage
from schemas.fields import Arr, NonFinite
from schemas.msg_common import (
    MAX_BEAMS,
    Seq,
    VehicleName,
    _f64,
)


class Frame(WireMessage):
    """A laser scan plus its odometry increment (+ ground-truth pose when the source has one).

    ranges_m (d,) float32 in metres: finite values >= 0 or +inf ("no return"); NaN is rejected (an
    importer maps sensor error codes to 0 or +inf). odom_delta (3,) float64 (dx_m, dy_m, dtheta_rad)
    in the previous body frame; gt_pose (3,) float64 world pose or None.
    """

    SCHEMA = "hiermap.Frame"
    VERSION = 1
    DIM_CAPS = {"d": MAX_BEAMS}

    vehicle: VehicleName
    seq: Seq
    stamp_s: float
    ranges_m: Annotated[np.ndarray, Arr("float32", ("d",), inf=True, ge=0.0)]
    angle_min_rad: float
    angle_increment_rad: float
    max_range_m: Annotated[float, Field(ge=0.0)]
    odom_delta: Annotated[np.ndarray, Arr("float64", (3,))]
    gt_pose: Annotated[np.ndarray | None, Arr("float64", (3,), optional=True)] = None

    @classmethod
    def cross_check(cls, values: dict[str, Any], dims: dict[str, int], err: type[Exception]) -> None:
        if dims["d"] == 0:
            raise err("Frame.ranges_m: empty scan (0 beams)")
        if values["angle_increment_rad"] == 0.0:
            raise err("Frame.angle_increment_rad: 0.0 (beams would all share one bearing)")

    @classmethod
    def from_core(cls, frame: core.Frame, *, vehicle: str = "ugv1") -> Frame:
        return cls(
            vehicle=vehicle,
            seq=frame.seq,
            stamp_s=frame.stamp_s,
            ranges_m=np.ascontiguousarray(frame.ranges_m, dtype=np.float32),
            angle_min_rad=frame.angle_min_rad,
            angle_increment_rad=frame.angle_increment_rad,
            max_range_m=frame.max_range_m,
            odom_delta=_f64(frame.odom_delta),
            gt_pose=None if frame.gt_pose is None else _f64(frame.gt_pose),
        )

    def to_core(self) -> core.Frame:
        return core.Frame(
            seq=self.seq,
            stamp_s=self.stamp_s,
            ranges_m=self.ranges_m,
            angle_min_rad=self.angle_min_rad,
            angle_increment_rad=self.angle_increment_rad,
            max_range_m=self.max_range_m,
            odom_delta=self.odom_delta,
            gt_pose=self.gt_pose,
        )


class Label(WireMessage):
    """Segmentation of one frame (§3.3.1–3.3.2): submap/node ids, shift flags and reason, δ_app, δ_s.
    delta_app / delta_heading_rad may be NaN (undefined on the first frame)."""

    SCHEMA = "hiermap.Label"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    submap_id: Annotated[int, Field(ge=0)]
    node_id: Annotated[int, Field(ge=0)]
    submap_shift: bool
    node_shift: bool
    shift_reason: Literal["start", "heading", "appearance", "node", ""]
    delta_app: Annotated[float, NonFinite(nan=True)]
    delta_heading_rad: Annotated[float, NonFinite(nan=True)]
    travelled_m: Annotated[float, Field(ge=0.0)]
    odom_pose: Annotated[np.ndarray, Arr("float64", (3,))]

    @classmethod
    def from_core(cls, label: core.Label, *, vehicle: str = "ugv1") -> Label:
        return cls(
            vehicle=vehicle,
            seq=label.seq,
            submap_id=label.submap_id,
            node_id=label.node_id,
            submap_shift=bool(label.submap_shift),
            node_shift=bool(label.node_shift),
            shift_reason=label.shift_reason,
            delta_app=float(label.delta_app),
            delta_heading_rad=float(label.delta_heading_rad),
            travelled_m=float(label.travelled_m),
            odom_pose=_f64(label.odom_pose),
        )

    def to_core(self) -> core.Label:
        return core.Label(
            seq=self.seq,
            submap_id=self.submap_id,
            node_id=self.node_id,
            submap_shift=self.submap_shift,
            node_shift=self.node_shift,
            shift_reason=self.shift_reason,
            delta_app=self.delta_app,
            delta_heading_rad=self.delta_heading_rad,
            travelled_m=self.travelled_m,
            odom_pose=self.odom_pose,
        )
