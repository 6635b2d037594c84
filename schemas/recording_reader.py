"""MCAP reading: frames, images, typed messages, metadata and a summary of a hiermap recording.

Every failure (missing, truncated, corrupt, foreign file; invalid recorded message) becomes a
`RecordingError` naming the path, what is wrong and how to fix it. Layout: `schemas.recording`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.reader import McapReader, make_reader

from hiermap import types as core
from schemas.base import WireMessage
from schemas.codec import CODEC_NAME, decode
from schemas.errors import DecodeError, RecordingError
from schemas.keys import key_matches
from schemas.messages import BY_SCHEMA_ID, Frame, GeoImage


def _fix(path: Path) -> str:
    return (
        f"salvage what is readable with `hiermap recover {path} -o {path.stem}-fixed.mcap`, or re-create "
        f"it; a writer must be closed (use RecordingWriter as a context manager)"
    )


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
                f"writer was not closed); {_fix(self.path)}"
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
        return RecordingError(f"{path}: a recorded message is invalid: {exc}; {_fix(path)}")
    what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return RecordingError(
        f"{path}: not a readable MCAP recording (truncated or corrupt: {what[:200]}); {_fix(path)}"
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
                f"{message.log_time / 1e9:.6f} s is invalid: {exc}; {_fix(rec.path)}"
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
    """Summary of a recording: frames (all vehicles), frames_by_vehicle, beams (an int, or the sorted
    list when frames differ), has_ground_truth, has_image, images, duration_s, start_s, end_s,
    vehicles, messages, channels {topic: {count, schema, encoding}}, metadata {name: {k: v}}."""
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
        per_vehicle = dict.fromkeys(sorted(by_vehicle), 0)
        for _t, _lt, m in _iter_typed(rec, list(by_vehicle.values()), log_time_order=False):
            frames += 1
            per_vehicle[m.vehicle] = per_vehicle.get(m.vehicle, 0) + 1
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
        "frames_by_vehicle": per_vehicle,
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


def recording_length_m(path: str | Path) -> float:
    """Route length of a recording, metres, summed over its vehicles: along the ground-truth poses
    when it has them, else the odometry increments (the bundled-recordings table's column)."""
    info = recording_info(path)
    length = 0.0
    for vehicle in info["vehicles"] if len(info["vehicles"]) > 1 else [None]:
        frames = list(read_frames(path, vehicle=vehicle))
        if info["has_ground_truth"]:
            xy = np.array([f.gt_pose[:2] for f in frames])
            length += float(np.hypot(*np.diff(xy, axis=0).T).sum())
        else:
            length += float(sum(np.hypot(f.odom_delta[0], f.odom_delta[1]) for f in frames))
    return length
