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
foreign files, never a deep traceback; `recover_recording(src, dst)` salvages the readable part of a
damaged file (CLI: `hiermap recover`).
"""

from __future__ import annotations

from schemas.recording_reader import (
    read_frames,
    read_images,
    read_messages,
    read_metadata,
    recording_info,
    recording_length_m,
)
from schemas.recording_recover import recover_recording
from schemas.recording_writer import METADATA_NAME, WORLD_FRAME, RecordingWriter

__all__ = [
    "RecordingWriter",
    "read_frames",
    "read_images",
    "read_messages",
    "read_metadata",
    "recording_info",
    "recording_length_m",
    "recover_recording",
    "METADATA_NAME",
    "WORLD_FRAME",
]
