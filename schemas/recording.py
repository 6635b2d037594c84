"""MCAP recordings of hiermap: the file format every tool reads and writes.

Layout of a file written by `RecordingWriter` (zstd-chunked MCAP, indexed, with a summary):

* One typed channel per Zenoh key (`hiermap/ugv1/frame`, `hiermap/uav/uav1/image`, ...): message
  bytes are exactly the `hiermap-codec/1` bytes of `schemas.codec` (recorded == wire, bit-exact),
  channel `message_encoding` "hiermap-codec/1", schema record named by the schema id
  (`hiermap.Frame/1`, encoding "jsonschema", data = the message's exported JSON Schema), channel
  metadata `{"schema": <schema id>, "codec": "hiermap-codec/1"}`. Log/publish time = stamp in ns,
  MCAP `sequence` = seq mod 2^32.
* Foxglove channels (JSON encoding, well-known `foxglove.*` schemas) so the file opens in Foxglove:
  `/<v>/scan` (LaserScan at the dead-reckoned pose), `/<v>/odom` and `/<v>/gt` (PoseInFrame), all in
  frame "world"; `/uav/<u>/image` (CompressedImage). Dead reckoning starts at the first frame's
  ground-truth pose when there is one (so drift is visible against /gt), else at the origin.
* A metadata record "hiermap" with vehicle, prefix, codec and the caller's `metadata` (source,
  config, attribution, ...).

Readers raise `RecordingError` (path, what is wrong, how to fix) for missing, truncated, corrupt or
foreign files, never a deep traceback.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.reader import McapReader, make_reader
from mcap.writer import CompressionType, Writer
from pydantic_core import PydanticSerializationError, to_json

from hiermap import __version__
from hiermap import types as core
from hiermap.errors import InputError
from schemas import foxglove as fg
from schemas.base import WireMessage
from schemas.codec import CODEC_NAME, decode, encode
from schemas.errors import DecodeError, MessageError, RecordingError
from schemas.jsonschema import json_schema_bytes
from schemas.keys import Keys, key_matches, message_class_for_key
from schemas.messages import BY_SCHEMA_ID, Frame, GeoImage

__all__ = [
    "RecordingWriter",
    "read_frames",
    "read_images",
    "read_messages",
    "read_metadata",
    "recording_info",
    "METADATA_NAME",
    "WORLD_FRAME",
]

METADATA_NAME = "hiermap"
WORLD_FRAME = "world"
_FIX = "re-create it (e.g. `hiermap sim -o FILE` or `hiermap import ...`); a writer must be closed"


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
    ) -> None:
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
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        self._writer.start(profile="", library=f"hiermap/{__version__}")
        self._writer.add_metadata(METADATA_NAME, meta)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._dead_reckoned: dict[str, np.ndarray] = {}
        self._image_seq: dict[str, int] = {}
        self._closed = False

    # --- context manager -----------------------------------------------------------------------
    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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
    def write_message(self, key: str, msg: WireMessage, stamp_s: float) -> None:
        """Record any typed message on the channel named by its key (channel created on first use)."""
        if not isinstance(msg, WireMessage) or not type(msg).SCHEMA:
            raise InputError(f"msg: expected a schemas.messages message, got {type(msg).__name__}")
        cls = type(msg)
        if key not in self._channels:  # first message on this key: check it against the key table
            try:
                expected = message_class_for_key(key, self.prefix)
            except MessageError:
                expected = cls  # a key outside the table (e.g. a query reply topic): trust the caller
            if expected is not cls:
                raise InputError(f"key {key!r}: carries {expected.SCHEMA_ID}, not {cls.SCHEMA_ID}")
        log_time = _ns(stamp_s)
        channel_id = self._channel(
            key,
            cls.SCHEMA_ID,
            "jsonschema",
            lambda: json_schema_bytes(cls),
            CODEC_NAME,
            {"schema": cls.SCHEMA_ID, "codec": CODEC_NAME},
        )
        self._writer.add_message(channel_id, log_time, encode(msg), log_time, msg.seq % 2**32)

    def write_frame(self, frame: core.Frame, *, vehicle: str | None = None) -> None:
        """Record a frame on `<prefix>/<vehicle>/frame` (+ Foxglove scan, odometry and ground truth)."""
        v = vehicle or self.vehicle
        keys = self._keys if v == self.vehicle else Keys(self.prefix, v)
        msg = Frame.from_core(frame, vehicle=v)
        self.write_message(keys.frame, msg, frame.stamp_s)
        if not self.foxglove:
            return
        pose = self._dead_reckoned.get(v)
        if pose is None:
            pose = msg.gt_pose.copy() if msg.gt_pose is not None else np.zeros(3)
        pose = _compose(pose, msg.odom_delta)
        self._dead_reckoned[v] = pose
        ranges = np.where(np.isfinite(msg.ranges_m), msg.ranges_m, 0.0).astype(np.float64)
        n = msg.ranges_m.shape[0]
        stamp = fg.time(frame.stamp_s)
        self.write_foxglove(
            f"/{v}/scan",
            "foxglove.LaserScan",
            {
                "timestamp": stamp,
                "frame_id": WORLD_FRAME,
                "pose": fg.pose2d(*pose),
                "start_angle": msg.angle_min_rad,
                "end_angle": msg.angle_min_rad + (n - 1) * msg.angle_increment_rad,
                "ranges": np.round(ranges, 4).tolist(),
                "intensities": [],
            },
            frame.stamp_s,
        )
        self.write_foxglove(
            f"/{v}/odom",
            "foxglove.PoseInFrame",
            {"timestamp": stamp, "frame_id": WORLD_FRAME, "pose": fg.pose2d(*pose)},
            frame.stamp_s,
        )
        if msg.gt_pose is not None:
            self.write_foxglove(
                f"/{v}/gt",
                "foxglove.PoseInFrame",
                {"timestamp": stamp, "frame_id": WORLD_FRAME, "pose": fg.pose2d(*msg.gt_pose)},
                frame.stamp_s,
            )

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

    def write_foxglove(self, topic: str, schema_name: str, payload: dict, stamp_s: float) -> None:
        """Record a JSON Foxglove message (`foxglove.SceneUpdate`, `foxglove.FrameTransform`, ...)."""
        schema = fg.schema_for(schema_name)
        data = _to_strict_json(topic, payload)
        log_time = _ns(stamp_s)
        channel_id = self._channel(
            topic, schema_name, "jsonschema", lambda: json.dumps(schema).encode(), "json", {}
        )
        self._writer.add_message(channel_id, log_time, data, log_time)


# ------------------------------------------------------------------------------------------------
# reading


class _Open:
    """Open a recording for reading and turn every failure into a RecordingError."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(
                f"{self.path}: no such recording file; check the path "
                f"(`hiermap sim -o {self.path.name}` writes one)"
            )
        try:
            self.file: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot open ({exc.strerror})") from None
        try:
            self.reader: McapReader = make_reader(self.file, validate_crcs=True)
            self.summary = self.reader.get_summary()
        except Exception as exc:  # mcap raises McapError, struct.error, EOFError, ...
            self.file.close()
            raise _error(self.path, exc) from None
        if self.summary is None:
            self.file.close()
            raise RecordingError(
                f"{self.path}: the MCAP file has no summary section (truncated, or the "
                f"writer was not closed); {_FIX}"
            )

    def close(self) -> None:
        self.file.close()

    def typed_topics(self) -> dict[str, str]:
        """Topics of hiermap-codec channels -> schema id."""
        out = {}
        for ch in self.summary.channels.values():
            if ch.message_encoding == CODEC_NAME:
                out[ch.topic] = ch.metadata.get("schema") or self.summary.schemas[ch.schema_id].name
        return out


def _error(path: Path, exc: BaseException) -> RecordingError:
    if isinstance(exc, RecordingError):
        return exc
    if isinstance(exc, DecodeError):
        return RecordingError(f"{path}: a recorded message is invalid: {exc}; {_FIX}")
    what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return RecordingError(
        f"{path}: not a readable MCAP recording (truncated or corrupt: {what[:200]}); {_FIX}"
    )


def _iter_typed(
    rec: _Open, topics: Sequence[str] | None, *, log_time_order: bool = True
) -> Iterator[tuple[str, int, WireMessage]]:
    schema_of = rec.typed_topics()
    wanted = list(schema_of) if topics is None else [t for t in schema_of if t in topics]
    if not wanted:
        return
    for _schema, channel, message in rec.reader.iter_messages(topics=wanted, log_time_order=log_time_order):
        schema_id = schema_of[channel.topic]
        cls = BY_SCHEMA_ID.get(schema_id)
        if cls is None:
            raise RecordingError(
                f"{rec.path}: channel {channel.topic!r} has schema {schema_id!r}, unknown "
                f"to this hiermap (known: {sorted(BY_SCHEMA_ID)}); upgrade hiermap"
            )
        try:
            msg = decode(message.data, cls)
        except DecodeError as exc:
            raise RecordingError(
                f"{rec.path}: message on {channel.topic!r} at log time "
                f"{message.log_time / 1e9:.6f} s is invalid: {exc}; {_FIX}"
            ) from None
        yield channel.topic, message.log_time, msg


def read_messages(
    path: str | Path, *, keys: Sequence[str] | None = None
) -> Iterator[tuple[str, float, WireMessage]]:
    """Yield `(key, stamp_s, message)` of every typed channel in log-time order. `keys` filters by
    key expressions (exact keys or Zenoh wildcards such as `hiermap/*/belief`)."""
    rec = _Open(path)
    try:
        topics = None
        if keys is not None:
            topics = [t for t in rec.typed_topics() if any(key_matches(k, t) for k in keys)]
        for topic, log_time, msg in _iter_typed(rec, topics):
            yield topic, log_time / 1e9, msg
    except Exception as exc:
        raise _error(rec.path, exc) from None
    finally:
        rec.close()


def _frame_topics(rec: _Open) -> dict[str, str]:
    """vehicle -> frame topic."""
    return {
        t.split("/")[-2]: t
        for t, s in rec.typed_topics().items()
        if s == Frame.SCHEMA_ID and t.endswith("/frame") and t.count("/") >= 2
    }


def read_frames(path: str | Path, *, vehicle: str | None = None) -> Iterator[core.Frame]:
    """Yield the frames of one vehicle in seq order (vehicle None: the only vehicle in the file).

    The frames of the vehicle are loaded, sorted by seq (stable) and then yielded; duplicate seqs are
    an error."""
    rec = _Open(path)
    try:
        by_vehicle = _frame_topics(rec)
        if vehicle is None:
            if len(by_vehicle) > 1:
                raise RecordingError(
                    f"{rec.path}: frames of several vehicles {sorted(by_vehicle)}; pass "
                    f"vehicle=... (CLI: --vehicle)"
                )
            topics = list(by_vehicle.values())
        elif vehicle in by_vehicle:
            topics = [by_vehicle[vehicle]]
        else:
            raise RecordingError(f"{rec.path}: no frames of vehicle {vehicle!r}; it has {sorted(by_vehicle)}")
        msgs = [m for _t, _lt, m in _iter_typed(rec, topics, log_time_order=False)]
    except Exception as exc:
        rec.close()
        raise _error(rec.path, exc) from None
    rec.close()
    msgs.sort(key=lambda m: m.seq)
    for prev, cur in zip(msgs, msgs[1:], strict=False):
        if prev.seq == cur.seq:
            raise RecordingError(f"{rec.path}: two frames with seq {cur.seq}; each seq must be recorded once")
    for m in msgs:
        yield m.to_core()


def read_images(path: str | Path) -> list[core.GeoImage]:
    """Every recorded UAV image (all `<prefix>/uav/<u>/image` channels) in log-time order."""
    rec = _Open(path)
    try:
        topics = [t for t, s in rec.typed_topics().items() if s == GeoImage.SCHEMA_ID]
        return [m.to_core() for _t, _lt, m in _iter_typed(rec, topics)]
    except Exception as exc:
        raise _error(rec.path, exc) from None
    finally:
        rec.close()


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """All metadata records, by name (the writer's is under "hiermap")."""
    rec = _Open(path)
    try:
        return {m.name: dict(m.metadata) for m in rec.reader.iter_metadata()}
    except Exception as exc:
        raise _error(rec.path, exc) from None
    finally:
        rec.close()


def recording_info(path: str | Path) -> dict[str, Any]:
    """Summary of a recording: frames, beams, has_ground_truth, has_image, duration_s, vehicles,
    channels {topic: {count, schema, encoding}}, start_s, end_s, metadata."""
    rec = _Open(path)
    try:
        summary = rec.summary
        stats = summary.statistics
        counts = dict(stats.channel_message_counts) if stats else {}
        channels = {}
        for cid, ch in sorted(summary.channels.items(), key=lambda kv: kv[1].topic):
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = {
                "count": int(counts.get(cid, 0)),
                "schema": schema.name if schema else "",
                "encoding": ch.message_encoding,
            }
        by_vehicle = _frame_topics(rec)
        frames, beams, has_gt = 0, set(), False
        for _t, _lt, m in _iter_typed(rec, list(by_vehicle.values()), log_time_order=False):
            frames += 1
            beams.add(int(m.ranges_m.shape[0]))
            has_gt = has_gt or m.gt_pose is not None
        metadata = {m.name: dict(m.metadata) for m in rec.reader.iter_metadata()}
        start = stats.message_start_time / 1e9 if stats and stats.message_count else 0.0
        end = stats.message_end_time / 1e9 if stats and stats.message_count else 0.0
    except Exception as exc:
        raise _error(rec.path, exc) from None
    finally:
        rec.close()
    images = sum(c["count"] for c in channels.values() if c["schema"] == GeoImage.SCHEMA_ID)
    return {
        "path": str(rec.path),
        "frames": frames,
        "beams": min(beams) if len(beams) == 1 else sorted(beams),
        "has_ground_truth": has_gt,
        "has_image": images > 0,
        "images": images,
        "duration_s": end - start,
        "start_s": start,
        "end_s": end,
        "vehicles": sorted(by_vehicle),
        "messages": int(stats.message_count) if stats else 0,
        "channels": channels,
        "metadata": metadata,
    }
