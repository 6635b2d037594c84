"""The wire contract of hiermap: typed messages, key expressions, the codec, and MCAP recordings.

Imports pydantic, numpy and mcap, plus the plain data types of `hiermap.types` (no algorithms).

* `schemas.messages`: one pydantic message per dataflow stream (`Frame`, `Label`, `EigenFrame`,
  `EigenModel`, `Belief`, `LoopEvent`, `SubmapConfiguration`, `SubmapCloud`, `GeoImage`,
  `Diagnostics`, `NodeQueryReply`, `Verification`), each with a versioned `SCHEMA_ID` and
  `from_core`/`to_core`.
* `schemas.codec`: `encode(msg) -> bytes`, `decode(bytes, cls)`, `decode_any(bytes, encoding)`,
  `encoding_string(cls)`; bad payloads raise `schemas.errors.DecodeError` only.
* `schemas.keys`: `Keys(prefix, vehicle)`, the key table, wildcard matching.
* `schemas.recording`: `RecordingWriter`, `read_frames`, `read_images`, `read_messages`,
  `read_metadata`, `recording_info` (MCAP; errors are `schemas.errors.RecordingError`).
* `schemas.export`: `python -m schemas.export OUTDIR` writes the JSON Schemas (`schemas/json/`).

See docs/wire.md for layouts, validation rules and the Foxglove topics.
"""
