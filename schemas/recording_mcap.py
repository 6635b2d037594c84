"""`McapWriter`: mcap's `Writer` with a cheaper `add_message` that writes the same bytes.

mcap's pure-Python `Writer.add_message` builds a `Message` record object and writes its six fields
through separate `struct.pack` calls into the chunk buffer (~11 µs a message here; a recorder writes
8 a frame with the Foxglove channels). This one packs the record header once and updates the same
statistics, chunk message index and chunk bounds, in the same order, so the file is byte-for-byte
what `Writer.add_message` writes (tested). It relies on `Writer`'s private state, so it is used
only with the mcap release it was checked against (`FAST_MCAP_VERSIONS`) and a chunked writer;
anything else takes the library's own `add_message`.
"""

from __future__ import annotations

import struct

import mcap
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

FAST_MCAP_VERSIONS = ("1.6.0",)
_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time


class McapWriter(Writer):
    """`mcap.writer.Writer` (same arguments) whose `add_message` is the packed fast path above."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._fast = (
            getattr(mcap, "__version__", "") in FAST_MCAP_VERSIONS
            and getattr(self, "_Writer__chunk_builder", None) is not None
            and hasattr(self, "_Writer__statistics")
            and hasattr(self, "_Writer__chunk_size")
        )

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0:
            stats.message_start_time = log_time
        else:
            stats.message_start_time = min(log_time, stats.message_start_time)
        stats.message_end_time = max(log_time, stats.message_end_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if chunk.num_messages == 0:
            chunk.message_start_time = log_time
        else:
            chunk.message_start_time = min(chunk.message_start_time, log_time)
        chunk.message_end_time = max(chunk.message_end_time, log_time)
        index = chunk.message_indices.get(channel_id)
        if not index:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = chunk.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        chunk.num_messages += 1
        buf.write(_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]
