"""The hiermap wire messages: one class per row of the dataflow table (architecture.md).

Every message carries `vehicle` (the owner: a UGV, or the UAV for images) and `seq` (the frame
sequence number it belongs to; state messages carry the seq at which they were produced). Each has a
versioned schema id (`Frame.SCHEMA_ID == "hiermap.Frame/1"`) and converts to and from the core
dataclasses of `hiermap.types` with `from_core(obj, ...)` / `to_core()`. Field names carry units and
frames; array shapes are declared with `Arr` (see `schemas.fields`) and enforced by construction and
by the codec. Validation rules are listed in docs/wire.md.
"""

from __future__ import annotations

from schemas.base import WireMessage
from schemas.msg_common import (
    MAX_BEAMS,
    MAX_CLOUD_POINTS,
    MAX_EIGEN_DIM,
    MAX_IMAGE_BYTES,
    MAX_SUBMAPS,
    MAX_TOPK,
    PROB_TOL,
)
from schemas.msg_diag import Diagnostics
from schemas.msg_eigen import EigenFrame, EigenModel
from schemas.msg_filter import Belief, LoopEvent, NodeQueryReply
from schemas.msg_map import GeoImage, SubmapCloud, SubmapConfiguration
from schemas.msg_scan import Frame, Label
from schemas.msg_verification import Verification

__all__ = [
    "MAX_BEAMS",
    "MAX_CLOUD_POINTS",
    "MAX_EIGEN_DIM",
    "MAX_IMAGE_BYTES",
    "MAX_SUBMAPS",
    "MAX_TOPK",
    "PROB_TOL",
    "Frame",
    "Label",
    "EigenFrame",
    "EigenModel",
    "Belief",
    "LoopEvent",
    "SubmapConfiguration",
    "SubmapCloud",
    "GeoImage",
    "Diagnostics",
    "NodeQueryReply",
    "Verification",
    "MESSAGE_CLASSES",
    "BY_SCHEMA_ID",
]

MESSAGE_CLASSES: tuple[type[WireMessage], ...] = (
    Frame,
    Label,
    EigenFrame,
    EigenModel,
    Belief,
    LoopEvent,
    SubmapConfiguration,
    SubmapCloud,
    GeoImage,
    Diagnostics,
    NodeQueryReply,
    Verification,
)
BY_SCHEMA_ID: dict[str, type[WireMessage]] = {c.SCHEMA_ID: c for c in MESSAGE_CLASSES}
