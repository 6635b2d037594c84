"""JSON schemas and payload helpers for the Foxglove well-known types we write into recordings.

Foxglove renders a JSON-encoded MCAP channel as a built-in type when its schema is named
`foxglove.<Type>` and the message has that type's fields (times as `{sec, nsec}`, bytes as base64).
The schemas below are written here from the published field lists of foxglove.LaserScan,
PoseInFrame, FrameTransform, CompressedImage and SceneUpdate (only what we emit is detailed; other
SceneEntity primitive lists are plain arrays of objects).
"""

from __future__ import annotations

import base64
import math
from typing import Any

from hiermap.errors import InputError

_NUM = {"type": "number"}
TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
DURATION = {
    "type": "object",
    "title": "duration",
    "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
VECTOR3 = {"type": "object", "title": "foxglove.Vector3", "properties": {k: _NUM for k in "xyz"}}
POINT3 = {"type": "object", "title": "foxglove.Point3", "properties": {k: _NUM for k in "xyz"}}
QUATERNION = {"type": "object", "title": "foxglove.Quaternion", "properties": {k: _NUM for k in "xyzw"}}
COLOR = {"type": "object", "title": "foxglove.Color", "properties": {k: _NUM for k in "rgba"}}
POSE = {
    "type": "object",
    "title": "foxglove.Pose",
    "properties": {"position": VECTOR3, "orientation": QUATERNION},
}
_STR = {"type": "string"}


def _obj(title: str, **props: Any) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


def _arr(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_SPHERE = _obj("foxglove.SpherePrimitive", pose=POSE, size=VECTOR3, color=COLOR)
_CUBE = _obj("foxglove.CubePrimitive", pose=POSE, size=VECTOR3, color=COLOR)
_ARROW = _obj(
    "foxglove.ArrowPrimitive",
    pose=POSE,
    shaft_length=_NUM,
    shaft_diameter=_NUM,
    head_length=_NUM,
    head_diameter=_NUM,
    color=COLOR,
)
_LINE = _obj(
    "foxglove.LinePrimitive",
    type={"type": "integer", "description": "0 strip, 1 loop, 2 list"},
    pose=POSE,
    thickness=_NUM,
    scale_invariant={"type": "boolean"},
    points=_arr(POINT3),
    color=COLOR,
    colors=_arr(COLOR),
    indices=_arr({"type": "integer", "minimum": 0}),
)
_TEXT = _obj(
    "foxglove.TextPrimitive",
    pose=POSE,
    billboard={"type": "boolean"},
    font_size=_NUM,
    scale_invariant={"type": "boolean"},
    color=COLOR,
    text=_STR,
)
_ANY_LIST = _arr({"type": "object"})
_ENTITY = _obj(
    "foxglove.SceneEntity",
    timestamp=TIME,
    frame_id=_STR,
    id=_STR,
    lifetime=DURATION,
    frame_locked={"type": "boolean"},
    metadata=_arr(_obj("foxglove.KeyValuePair", key=_STR, value=_STR)),
    arrows=_arr(_ARROW),
    cubes=_arr(_CUBE),
    spheres=_arr(_SPHERE),
    cylinders=_ANY_LIST,
    lines=_arr(_LINE),
    triangles=_ANY_LIST,
    texts=_arr(_TEXT),
    models=_ANY_LIST,
)
_DELETION = _obj(
    "foxglove.SceneEntityDeletion",
    timestamp=TIME,
    type={"type": "integer", "description": "0 matching id, 1 all"},
    id=_STR,
)

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LaserScan": _obj(
        "foxglove.LaserScan",
        timestamp=TIME,
        frame_id=_STR,
        pose=POSE,
        start_angle=_NUM,
        end_angle=_NUM,
        ranges=_arr(_NUM),
        intensities=_arr(_NUM),
    ),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", timestamp=TIME, frame_id=_STR, pose=POSE),
    "foxglove.FrameTransform": _obj(
        "foxglove.FrameTransform",
        timestamp=TIME,
        parent_frame_id=_STR,
        child_frame_id=_STR,
        translation=VECTOR3,
        rotation=QUATERNION,
    ),
    "foxglove.CompressedImage": _obj(
        "foxglove.CompressedImage",
        timestamp=TIME,
        frame_id=_STR,
        data={"type": "string", "contentEncoding": "base64"},
        format=_STR,
    ),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", deletions=_arr(_DELETION), entities=_arr(_ENTITY)),
}
"""Foxglove schema name -> JSON schema (what `RecordingWriter.write_foxglove` accepts)."""


def schema_for(name: str) -> dict[str, Any]:
    if name not in SCHEMAS:
        raise InputError(
            f"schema_name: {name!r} is not a supported Foxglove type; use one of {sorted(SCHEMAS)}"
        )
    return SCHEMAS[name]


def time(stamp_s: float) -> dict[str, int]:
    """`{sec, nsec}` of a non-negative time in seconds (rounded to the nanosecond)."""
    ns = max(0, round(stamp_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def quaternion_yaw(theta_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta_rad / 2.0), "w": math.cos(theta_rad / 2.0)}


def pose2d(x_m: float, y_m: float, theta_rad: float = 0.0, z_m: float = 0.0) -> dict[str, Any]:
    """A foxglove.Pose for a planar pose (x, y, heading)."""
    return {
        "position": {"x": float(x_m), "y": float(y_m), "z": float(z_m)},
        "orientation": quaternion_yaw(float(theta_rad)),
    }


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")
