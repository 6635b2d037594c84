"""Wire message of the geometric verification stage (`hiermap.verify`; not in the thesis):
`Verification`, one per frame, published on `<prefix>/<vehicle>/verify`.

The verify stage registers the current scan (ICP) against the stored scans of the node the Bayes
filter names and scores the fit; this message carries `hiermap.types.Verification` field for field.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import Field

from hiermap import types as core
from schemas.base import WireMessage
from schemas.fields import Arr
from schemas.msg_common import NodeId, Seq, VehicleName, _f64


class Verification(WireMessage):
    """Geometric verification of the filter's claim at one frame.

    node_id / submap_id: the verified claim (NO_NODE = -1: nothing to verify); matched_seq: the stored
    frame nearest to the registered pose (the best registration's frame or a neighbour on its pass;
    -1 if none); T_matched_scan (3,) float64
    (x_m, y_m, theta_rad): pose of the current scan in that stored frame's sensor frame;
    inlier_ratio in [0, 1]; rms_m >= 0 (RMS of the inliers, metres); score >= 0
    (inlier_ratio / max(rms_m, floor) x corridor factor^p, 0 when unverified); confidence: the score the
    precision-recall sweep thresholds (finite, defined on every frame).
    """

    SCHEMA = "hiermap.Verification"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    node_id: NodeId = core.NO_NODE
    submap_id: NodeId = core.NO_NODE
    matched_seq: Annotated[int, Field(ge=-1)] = -1
    T_matched_scan: Annotated[np.ndarray, Arr("float64", (3,))]
    inlier_ratio: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    rms_m: Annotated[float, Field(ge=0.0)] = 0.0
    score: Annotated[float, Field(ge=0.0)] = 0.0
    confidence: float = 0.0

    @classmethod
    def cross_check(cls, values: dict[str, Any], dims: dict[str, int], err: type[Exception]) -> None:
        if values["matched_seq"] >= 0 and values["node_id"] == core.NO_NODE:
            raise err(
                f"Verification.matched_seq: {values['matched_seq']} but node_id is {core.NO_NODE} "
                "(a matched stored frame needs the node it belongs to)"
            )

    @classmethod
    def from_core(cls, v: core.Verification, *, vehicle: str = "ugv1") -> Verification:
        return cls(
            vehicle=vehicle,
            seq=v.seq,
            node_id=v.node_id,
            submap_id=v.submap_id,
            matched_seq=v.matched_seq,
            T_matched_scan=_f64(v.T_matched_scan),
            inlier_ratio=float(v.inlier_ratio),
            rms_m=float(v.rms_m),
            score=float(v.score),
            confidence=float(v.confidence),
        )

    def to_core(self) -> core.Verification:
        return core.Verification(
            seq=self.seq,
            node_id=self.node_id,
            submap_id=self.submap_id,
            matched_seq=self.matched_seq,
            T_matched_scan=self.T_matched_scan,
            inlier_ratio=self.inlier_ratio,
            rms_m=self.rms_m,
            score=self.score,
            confidence=self.confidence,
        )
