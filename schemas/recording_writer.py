"""MCAP writing: `RecordingWriter` (typed codec channels + Foxglove JSON channels + metadata).

The file layout is described in `schemas.recording` and docs/wire.md.
"""

from __future__ import annotations

import functools
import json
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, TypeVar

import numpy as np
from mcap.writer import CompressionType
from pydantic_core import PydanticSerializationError, to_json

from hiermap import __version__
from hiermap import types as core
from hiermap.errors import InputError
from schemas import foxglove as fg
from schemas.base import WireMessage
from schemas.codec import CODEC_NAME, encode
from schemas.errors import MessageError, RecordingError
from schemas.jsonschema import json_schema_bytes
from schemas.keys import Keys, message_class_for_key
from schemas.messages import Frame, GeoImage
from schemas.recording_mcap import McapWriter

METADATA_NAME = "hiermap"
WORLD_FRAME = "world"


def _ns(stamp_s: float) -> int:
    if not isinstance(stamp_s, (int, float)) or not math.isfinite(stamp_s) or stamp_s < 0:
        raise InputError(f"stamp_s: {stamp_s!r} must be a finite time >= 0 s (MCAP log times are unsigned)")
    return round(stamp_s * 1e9)


def _compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """pose ⊕ delta for planar poses (x, y, theta); delta expressed in pose's body frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array(
        [
            pose[0] + c * delta[0] - s * delta[1],
            pose[1] + s * delta[0] + c * delta[1],
            math.atan2(math.sin(pose[2] + delta[2]), math.cos(pose[2] + delta[2])),
        ]
    )


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, bytes):
        return fg.b64(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _to_strict_json(topic: str, payload: dict) -> bytes:
    """Compact JSON (pydantic-core, fast); NaN/inf are rejected since JSON has no spelling for them."""
    try:
        data = to_json(payload, fallback=_json_default, inf_nan_mode="constants")
        if b"NaN" in data or b"Infinity" in data:  # maybe inside a string: let the strict encoder decide
            data = json.dumps(payload, default=_json_default, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError, PydanticSerializationError) as exc:
        raise InputError(
            f"payload for {topic!r}: not JSON-serialisable ({exc}); NaN/inf are not JSON"
        ) from None
    return data


F = TypeVar("F", bound=Callable[..., None])


def _locked(method: F) -> F:
    """Serialize calls: a recorder may write from several subscriber threads."""

    @functools.wraps(method)
    def wrapper(self: RecordingWriter, *args: Any, **kwargs: Any) -> None:
        with self._lock:
            method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


class RecordingWriter:
    """Write frames, UAV images, typed messages and Foxglove visuals into one MCAP file.

    Use as a context manager (`with RecordingWriter("run.mcap", metadata={"source": ...}) as rec:`);
    the file is complete (summary, indexes) only after `close()`.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        vehicle: str = "ugv1",
        metadata: dict[str, str] | None = None,
        foxglove: bool = True,
        prefix: str = "hiermap",
        foxglove_scan_every: int = 1,
    ) -> None:
        if foxglove_scan_every < 1:
            raise InputError(f"foxglove_scan_every: must be >= 1, got {foxglove_scan_every}")
        self.foxglove_scan_every = foxglove_scan_every
        self._scan_count: dict[str, int] = {}
        self.path = Path(path)
        self.vehicle = vehicle
        self.prefix = prefix
        self.foxglove = foxglove
        try:
            self._keys = Keys(prefix, vehicle)
        except MessageError as exc:
            raise InputError(str(exc)) from None
        meta = {"vehicle": vehicle, "prefix": prefix, "codec": CODEC_NAME, "hiermap_version": __version__}
        for k, v in (metadata or {}).items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise InputError(
                    f"metadata[{k!r}]: keys and values must be str, got {type(v).__name__} "
                    f"(json.dumps structured values first)"
                )
            meta[k] = v
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(
                f"{self.path}: cannot create the recording ({exc.strerror}); "
                f"check the directory exists and is writable"
            ) from None
        self._writer = McapWriter(self._file, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        self._writer.start(profile="", library=f"hiermap/{__version__}")
        self._writer.add_metadata(METADATA_NAME, meta)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._dead_reckoned: dict[str, np.ndarray] = {}
        self._image_seq: dict[str, int] = {}
        self._closed = False
        self._lock = threading.RLock()

    # --- context manager -----------------------------------------------------------------------
    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @_locked
    def close(self) -> None:
        """Write the summary and indexes and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    # --- channels ------------------------------------------------------------------------------
    def _channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: Callable[[], bytes],
        message_encoding: str,
        metadata: dict[str, str],
    ) -> int:
        if self._closed:
            raise InputError(f"{self.path}: the recording is closed; open a new RecordingWriter")
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != schema_name:
                raise InputError(
                    f"topic {topic!r}: already carries {known[1]}, cannot also carry {schema_name}"
                )
            return known[0]
        schema_id = self._schemas.get(schema_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(schema_name, schema_encoding, schema_data())
            self._schemas[schema_name] = schema_id
        channel_id = self._writer.register_channel(topic, message_encoding, schema_id, metadata)
        self._channels[topic] = (channel_id, schema_name)
        return channel_id

    # --- typed messages ------------------------------------------------------------------------
    @_locked
    def write_message(self, key: str, msg: WireMessage, stamp_s: float) -> None:
        """Record any typed message on the channel named by its key (channel created on first use)."""
        if not isinstance(msg, WireMessage) or not type(msg).SCHEMA:
            raise InputError(f"msg: expected a schemas.messages message, got {type(msg).__name__}")
        self._write_typed(key, type(msg), encode(msg), stamp_s, msg.seq)

    @_locked
    def write_encoded(
        self, key: str, cls: type[WireMessage], payload: bytes, stamp_s: float, seq: int
    ) -> None:
        """Record codec bytes of a `cls` message as they are (no decode, no re-encode): what a recorder
        received. The caller vouches that `payload` decodes as `cls` with this `seq` (e.g. it decoded
        it): the readers refuse a file holding one message that does not decode."""
        if not isinstance(payload, (bytes, bytearray)):
            raise InputError(f"payload: expected codec bytes, got {type(payload).__name__}")
        self._write_typed(key, cls, bytes(payload), stamp_s, seq)

    def _write_typed(self, key: str, cls: type[WireMessage], data: bytes, stamp_s: float, seq: int) -> None:
        known = self._channels.get(key)
        if known is not None and known[1] == cls.SCHEMA_ID:
            channel_id = known[0]
        else:  # first message on this key: check it against the key table, register the channel
            try:
                expected = message_class_for_key(key, self.prefix)
            except MessageError:
                expected = cls  # a key outside the table (e.g. a query reply topic): trust the caller
            if expected is not cls:
                raise InputError(f"key {key!r}: carries {expected.SCHEMA_ID}, not {cls.SCHEMA_ID}")
            channel_id = self._channel(
                key,
                cls.SCHEMA_ID,
                "jsonschema",
                lambda: json_schema_bytes(cls),
                CODEC_NAME,
                {"schema": cls.SCHEMA_ID, "codec": CODEC_NAME},
            )
        if self._closed:
            raise InputError(f"{self.path}: the recording is closed; open a new RecordingWriter")
        log_time = _ns(stamp_s)
        self._writer.add_message(channel_id, log_time, data, log_time, seq % 2**32)

    @_locked
    def write_frame(self, frame: core.Frame, *, vehicle: str | None = None) -> None:
        """Record a frame on `<prefix>/<vehicle>/frame` (+ Foxglove scan, odometry and ground truth)."""
        self.write_frame_message(Frame.from_core(frame, vehicle=vehicle or self.vehicle))

    @_locked
    def write_frame_message(self, msg: Frame, payload: bytes | None = None) -> None:
        """`write_frame` of a wire `Frame` (its vehicle names the key); `payload` = its codec bytes when
        the caller has them (a recorder: written as received, not re-encoded)."""
        if not isinstance(msg, Frame):
            raise InputError(f"msg: expected a schemas.messages.Frame, got {type(msg).__name__}")
        v = msg.vehicle
        keys = self._keys if v == self.vehicle else Keys(self.prefix, v)
        data = encode(msg) if payload is None else payload
        self.write_encoded(keys.frame, Frame, data, msg.stamp_s, msg.seq)
        if not self.foxglove:
            return
        pose = self._dead_reckoned.get(v)
        if pose is None:
            pose = msg.gt_pose.copy() if msg.gt_pose is not None else np.zeros(3)
        pose = _compose(pose, msg.odom_delta)
        self._dead_reckoned[v] = pose
        stamp = fg.time(msg.stamp_s)
        count = self._scan_count.get(v, 0)
        self._scan_count[v] = count + 1
        if count % self.foxglove_scan_every == 0:
            self._write_foxglove_scan(v, msg, pose, msg.stamp_s)
        self.write_foxglove(
            f"/{v}/odom",
            "foxglove.PoseInFrame",
            {"timestamp": stamp, "frame_id": WORLD_FRAME, "pose": fg.pose2d(*pose)},
            msg.stamp_s,
        )
        if msg.gt_pose is not None:
            self.write_foxglove(
                f"/{v}/gt",
                "foxglove.PoseInFrame",
                {"timestamp": stamp, "frame_id": WORLD_FRAME, "pose": fg.pose2d(*msg.gt_pose)},
                msg.stamp_s,
            )

    def _write_foxglove_scan(self, v: str, msg: Frame, pose: np.ndarray, stamp_s: float) -> None:
        ranges = np.where(np.isfinite(msg.ranges_m), msg.ranges_m, 0.0).astype(np.float64)
        n = msg.ranges_m.shape[0]
        self.write_foxglove(
            f"/{v}/scan",
            "foxglove.LaserScan",
            {
                "timestamp": fg.time(stamp_s),
                "frame_id": WORLD_FRAME,
                "pose": fg.pose2d(*pose),
                "start_angle": msg.angle_min_rad,
                "end_angle": msg.angle_min_rad + (n - 1) * msg.angle_increment_rad,
                "ranges": np.round(ranges, 4).tolist(),
                "intensities": [],
            },
            stamp_s,
        )

    @_locked
    def write_image(self, image: core.GeoImage, *, uav: str = "uav1", stamp_s: float = 0.0) -> None:
        """Record a georeferenced image on `<prefix>/uav/<uav>/image` (PNG) + Foxglove CompressedImage."""
        seq = self._image_seq.get(uav, 0)
        self._image_seq[uav] = seq + 1
        try:
            key = self._keys.uav_image(uav)
        except MessageError as exc:
            raise InputError(str(exc)) from None
        msg = GeoImage.from_core(image, vehicle=uav, seq=seq, stamp_s=stamp_s)
        self.write_message(key, msg, stamp_s)
        if self.foxglove:
            self.write_foxglove(
                f"/uav/{uav}/image",
                "foxglove.CompressedImage",
                {
                    "timestamp": fg.time(stamp_s),
                    "frame_id": f"{uav}/image",
                    "data": fg.b64(msg.data),
                    "format": msg.format,
                },
                stamp_s,
            )

    @_locked
    def write_foxglove(self, topic: str, schema_name: str, payload: dict, stamp_s: float) -> None:
        """Record a JSON Foxglove message (`foxglove.SceneUpdate`, `foxglove.FrameTransform`, ...)."""
        schema = fg.schema_for(schema_name)
        data = _to_strict_json(topic, payload)
        log_time = _ns(stamp_s)
        channel_id = self._channel(
            topic, schema_name, "jsonschema", lambda: json.dumps(schema).encode(), "json", {}
        )
        self._writer.add_message(channel_id, log_time, data, log_time)
