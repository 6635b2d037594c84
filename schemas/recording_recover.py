"""Salvage a damaged MCAP recording: copy every record that can still be read into a valid file.

A process that dies while writing (a killed recorder, a full disk) leaves a file without summary or
footer, which the readers reject. `recover_recording` streams the file from the start, keeps each
chunk whose CRC checks (skipping corrupt ones), stops at the truncation point, drops messages whose
channel or schema was lost or whose hiermap-codec bytes no longer decode, and writes the rest, with
the same schemas, channels, log times and metadata, into a new, indexed file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from hiermap import __version__
from schemas.codec import CODEC_NAME, decode
from schemas.errors import DecodeError, RecordingError
from schemas.messages import BY_SCHEMA_ID

RECOVERY_METADATA = "hiermap.recovery"


def recover_recording(src: str | Path, dst: str | Path) -> dict[str, Any]:
    """Copy the readable part of `src` into `dst`; returns counts (messages kept / dropped, chunks
    skipped, whether the file was truncated, the error that stopped the scan)."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise RecordingError(f"{src}: no such recording file; check the path")
    if src.resolve() == dst.resolve():
        raise RecordingError(f"{dst}: write the recovered copy to another file than the source")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    skipped_chunks, stop = 0, ""

    def take(record: Any) -> None:
        if isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            messages.append(record)
        elif isinstance(record, Metadata):
            metadata.append(record)

    with open(src, "rb") as f:
        try:
            for record in StreamReader(f, emit_chunks=True, record_size_limit=1 << 30).records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception:  # CRC mismatch or undecompressable: lose this chunk only
                        skipped_chunks += 1
                        continue
                    for r in inner:
                        take(r)
                else:
                    take(record)
        except Exception as exc:  # truncation or garbage: keep what came before
            stop = (f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)[:200]
    if not messages and not channels and not metadata:
        raise RecordingError(
            f"{src}: nothing readable (not an MCAP recording, or damaged from the start: "
            f"{stop or 'no records'})"
        )
    kept, dropped = _write(dst, schemas, channels, messages, metadata, src, stop, skipped_chunks)
    return {
        "source": str(src),
        "output": str(dst),
        "messages_kept": kept,
        "messages_dropped": dropped,
        "chunks_skipped": skipped_chunks,
        "truncated": bool(stop),
        "stopped_at": stop,
        "channels": len({c.topic for c in channels.values()}),
    }


def _valid(message: Message, channel: Channel, schemas: dict[int, Schema]) -> bool:
    if channel.message_encoding != CODEC_NAME:
        return True
    schema = schemas.get(channel.schema_id)
    cls = BY_SCHEMA_ID.get(channel.metadata.get("schema") or (schema.name if schema else ""))
    if cls is None:
        return False
    try:
        decode(message.data, cls)
    except DecodeError:
        return False
    return True


def _write(
    dst: Path,
    schemas: dict[int, Schema],
    channels: dict[int, Channel],
    messages: list[Message],
    metadata: list[Metadata],
    src: Path,
    stop: str,
    skipped_chunks: int,
) -> tuple[int, int]:
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        out = open(dst, "wb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordingError(f"{dst}: cannot create the recovered recording ({exc.strerror})") from None
    kept = dropped = 0
    with out:
        writer = Writer(out, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        writer.start(profile="", library=f"hiermap/{__version__} (recovered)")
        for record in metadata:
            writer.add_metadata(record.name, dict(record.metadata))
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for message in messages:
            channel = channels.get(message.channel_id)
            if (
                channel is None
                or (channel.schema_id and channel.schema_id not in schemas)
                or not _valid(message, channel, schemas)
            ):
                dropped += 1
                continue
            if channel.id not in channel_ids:
                sid = 0
                if channel.schema_id:
                    if channel.schema_id not in schema_ids:
                        s = schemas[channel.schema_id]
                        schema_ids[channel.schema_id] = writer.register_schema(s.name, s.encoding, s.data)
                    sid = schema_ids[channel.schema_id]
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, sid, dict(channel.metadata)
                )
            writer.add_message(
                channel_ids[channel.id],
                message.log_time,
                message.data,
                message.publish_time,
                message.sequence,
            )
            kept += 1
        writer.add_metadata(
            RECOVERY_METADATA,
            {
                "source": str(src),
                "messages_kept": str(kept),
                "messages_dropped": str(dropped),
                "chunks_skipped": str(skipped_chunks),
                "stopped_at": stop or "end of file",
            },
        )
        writer.finish()
    return kept, dropped
