"""The batch envelope `hiermap-batch/1`: several consecutive messages of one key in one Zenoh sample.

A stage that finds several seqs ready at once (back-pressure at `--rate max`) publishes its outputs
for those seqs as one sample instead of one `put` per seq; every receiver unpacks it into the same
per-seq items a plain sample gives (payload, encoding, chain link). Per-message costs that do not
depend on the size (a put, the router's routing, a delivery per subscriber, a wake-up) are then
paid once per batch. A batch never holds one message: a single message travels as a plain sample,
so at a paced rate (75 Hz) the wire is what it was. Journals and history replies stay per seq.

Layout (all integers little-endian):

```
offset 0    4 bytes    magic "HMB1"
offset 4    uint32     n = number of messages, 2 <= n <= MAX_BATCH_COUNT
offset 8    n x 12     index: int64 prev (the item's chain link, >= -1), uint32 length (>= 8)
then                   the n items' codec bytes (`hiermap-codec/1`), back to back, in publish order
```

The sample's encoding is `application/x-hiermap-batch;<schema id>` (every item has that schema and
travels, unpacked, as `application/octet-stream;<schema id>`); its attachment is the first item's
`prev`, like a plain sample's. The whole sample is at most `MAX_BATCH_BYTES`. `unpack` checks the
envelope (magic, count, index, lengths, total size) and raises `BatchError` naming the field and
its value for a bad one, so it is rejected whole; the items themselves are checked by the usual
`codec.decode` of each consumer, one by one, like plain samples.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

from schemas.errors import DecodeError

BATCH_MAGIC = b"HMB1"
BATCH_PREFIX = "application/x-hiermap-batch"
ITEM_PREFIX = "application/octet-stream"
MAX_BATCH_COUNT = 64  # messages per batch (the sender splits longer runs)
MAX_BATCH_BYTES = 1 << 20  # bytes per batch sample; a larger single message travels plain
_HEAD = struct.Struct("<4sI")
_ENTRY = struct.Struct("<qI")
_MIN_ITEM = 8  # a codec payload is at least magic + header length


class BatchError(DecodeError):
    """A batch envelope that is not well formed (the message names the field and its value)."""


def is_batch(encoding: str) -> bool:
    return encoding.startswith(BATCH_PREFIX)


def batch_encoding(item_encoding: str) -> str | None:
    """The batch encoding for items of `item_encoding` (`application/octet-stream;<schema>`); None
    when such items cannot be batched (another encoding)."""
    head, sep, schema = item_encoding.partition(";")
    if head != ITEM_PREFIX or not sep:
        return None
    return f"{BATCH_PREFIX};{schema}"


def item_encoding(encoding: str) -> str:
    """The encoding of the items of a batch sample of `encoding`."""
    _head, sep, schema = encoding.partition(";")
    return f"{ITEM_PREFIX};{schema}" if sep else ITEM_PREFIX


def envelope_size(payload_sizes: Iterable[int]) -> int:
    sizes = list(payload_sizes)
    return _HEAD.size + _ENTRY.size * len(sizes) + sum(sizes)


def pack(items: list[tuple[int, bytes]]) -> bytes:
    """One envelope for `items` = [(prev, codec payload), ...] in publish order. Raises BatchError
    for what `unpack` would refuse (count, sizes, links): the sender splits before calling."""
    n = len(items)
    if not 2 <= n <= MAX_BATCH_COUNT:
        raise BatchError(f"Batch.count: {n} messages, a batch holds 2..{MAX_BATCH_COUNT}")
    index = bytearray(_HEAD.pack(BATCH_MAGIC, n))
    for prev, payload in items:
        if prev < -1 or len(payload) < _MIN_ITEM:
            raise BatchError(f"Batch.index: prev {prev}, length {len(payload)} (need >= -1, >= {_MIN_ITEM})")
        index += _ENTRY.pack(prev, len(payload))
    out = b"".join([bytes(index), *(p for _prev, p in items)])
    if len(out) > MAX_BATCH_BYTES:
        raise BatchError(f"Batch.size: {len(out)} bytes, at most {MAX_BATCH_BYTES}")
    return out


def unpack(data: bytes) -> list[tuple[int, bytes]]:
    """[(prev, codec payload), ...] of an envelope, in publish order; raises BatchError (the field
    and the value) for a bad envelope. The items' codec bytes are not looked at."""
    size = len(data)
    if size > MAX_BATCH_BYTES:
        raise BatchError(f"Batch.size: {size} bytes, at most {MAX_BATCH_BYTES}")
    if size < _HEAD.size:
        raise BatchError(f"Batch.size: {size} bytes, shorter than the {_HEAD.size}-byte head")
    magic, n = _HEAD.unpack_from(data, 0)
    if magic != BATCH_MAGIC:
        raise BatchError(f"Batch.magic: {magic!r} is not {BATCH_MAGIC!r}")
    if not 2 <= n <= MAX_BATCH_COUNT:
        raise BatchError(f"Batch.count: {n}, a batch holds 2..{MAX_BATCH_COUNT} messages")
    pos = _HEAD.size + _ENTRY.size * n
    if pos > size:
        raise BatchError(f"Batch.index: {n} entries need {pos} bytes, the sample has {size}")
    entries = [_ENTRY.unpack_from(data, _HEAD.size + _ENTRY.size * i) for i in range(n)]
    out: list[tuple[int, bytes]] = []
    for i, (prev, length) in enumerate(entries):
        if prev < -1:
            raise BatchError(f"Batch.index[{i}].prev: {prev} (a chain link is a seq >= -1)")
        if length < _MIN_ITEM:
            raise BatchError(f"Batch.index[{i}].length: {length} bytes, a message has at least {_MIN_ITEM}")
        end = pos + length
        if end > size:
            raise BatchError(f"Batch.index[{i}].length: {length} bytes from offset {pos} overrun {size}")
        out.append((prev, data[pos:end]))
        pos = end
    if pos != size:
        raise BatchError(f"Batch.size: {size - pos} trailing bytes after {n} messages")
    return out
