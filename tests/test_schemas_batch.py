"""The batch envelope `hiermap-batch/1` (`schemas/batch.py`): round trip of real codec payloads, the
encodings, and every rejection path of `unpack` (each names the field and the value), plus a seeded
fuzz: a damaged envelope is either refused with `BatchError` or unpacks into items that still sum
to the sample's size (never another exception)."""

from __future__ import annotations

import random
import struct
from pathlib import Path

import pytest

from schemas import batch, codec
from schemas import messages as m
from schemas.recording import read_frames

ACES = str(Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap")


@pytest.fixture(scope="module")
def payloads() -> list[bytes]:
    return [codec.encode(m.Frame.from_core(f)) for f in list(read_frames(ACES))[:10]]


def test_round_trip_keeps_order_links_and_bytes(payloads: list[bytes]) -> None:
    items = [(i - 1, p) for i, p in enumerate(payloads)]
    env = batch.pack(items)
    assert env[:4] == batch.BATCH_MAGIC and len(env) == batch.envelope_size(len(p) for p in payloads)
    back = batch.unpack(env)
    assert back == items
    seqs = [codec.decode(p, m.Frame).seq for _prev, p in back]
    assert seqs == [codec.decode(p, m.Frame).seq for p in payloads]
    # links need not be consecutive (a stage that dropped a seq) nor distinct (two messages at one seq)
    odd = [(-1, payloads[0]), (5, payloads[1]), (5, payloads[2])]
    assert batch.unpack(batch.pack(odd)) == odd


def test_encodings() -> None:
    item = codec.encoding_string(m.Label)
    enc = batch.batch_encoding(item)
    assert enc == "application/x-hiermap-batch;hiermap.Label/1" and batch.is_batch(enc)
    assert batch.item_encoding(enc) == item and not batch.is_batch(item)
    assert batch.batch_encoding("hiermap/poke") is None and batch.batch_encoding("text/plain;x") is None


def test_pack_refuses_what_unpack_would(payloads: list[bytes]) -> None:
    with pytest.raises(batch.BatchError, match=r"Batch.count: 1 messages"):
        batch.pack([(-1, payloads[0])])
    with pytest.raises(batch.BatchError, match=r"Batch.count: 65 messages"):
        batch.pack([(i - 1, payloads[0]) for i in range(batch.MAX_BATCH_COUNT + 1)])
    with pytest.raises(batch.BatchError, match=r"prev -2"):
        batch.pack([(-2, payloads[0]), (0, payloads[1])])
    with pytest.raises(batch.BatchError, match=r"length 3"):
        batch.pack([(-1, payloads[0]), (0, b"abc")])
    big = b"HMW1" + bytes(batch.MAX_BATCH_BYTES // 2)
    with pytest.raises(batch.BatchError, match=r"Batch.size: \d+ bytes, at most 1048576"):
        batch.pack([(-1, big), (0, big)])


def _env(entries: list[tuple[int, int]], body: bytes, n: int | None = None, magic: bytes = b"HMB1") -> bytes:
    head = struct.pack("<4sI", magic, len(entries) if n is None else n)
    return head + b"".join(struct.pack("<qI", p, ln) for p, ln in entries) + body


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"HMB1", r"Batch.size: 4 bytes, shorter than the 8-byte head"),
        (_env([(-1, 8), (0, 8)], bytes(16), magic=b"HMW1"), r"Batch.magic: b'HMW1' is not b'HMB1'"),
        (_env([], b"", n=0), r"Batch.count: 0,"),
        (_env([(-1, 8)], bytes(8)), r"Batch.count: 1,"),
        (_env([], b"", n=65), r"Batch.count: 65,"),
        (_env([(-1, 8)], b"", n=3), r"Batch.index: 3 entries need 44 bytes, the sample has 20"),
        (_env([(-1, 8), (-7, 8)], bytes(16)), r"Batch.index\[1\].prev: -7"),
        (_env([(-1, 8), (0, 2)], bytes(10)), r"Batch.index\[1\].length: 2 bytes"),
        (_env([(-1, 8), (0, 9)], bytes(16)), r"Batch.index\[1\].length: 9 bytes from offset 40 overrun 48"),
        (_env([(-1, 8), (0, 8)], bytes(19)), r"Batch.size: 3 trailing bytes after 2 messages"),
        (b"HMB1" + bytes(batch.MAX_BATCH_BYTES), r"Batch.size: 1048580 bytes, at most 1048576"),
    ],
)
def test_unpack_rejects_a_bad_envelope_naming_field_and_value(data: bytes, match: str) -> None:
    with pytest.raises(batch.BatchError, match=match):
        batch.unpack(data)


def test_batch_error_is_a_decode_error() -> None:
    from hiermap.errors import InputError
    from schemas.errors import DecodeError

    assert issubclass(batch.BatchError, DecodeError) and issubclass(batch.BatchError, InputError)


def test_fuzz_damaged_envelopes_only_raise_batch_error(payloads: list[bytes]) -> None:
    env = batch.pack([(i - 1, p) for i, p in enumerate(payloads[:4])])
    rng = random.Random(7)
    refused = 0
    for _ in range(2000):
        data = bytearray(env)
        if rng.random() < 0.5:
            for _k in range(rng.randint(1, 4)):
                data[rng.randrange(min(len(data), 64))] = rng.randrange(256)  # head + index
        else:
            data = data[: rng.randrange(len(data))]
        try:
            items = batch.unpack(bytes(data))
        except batch.BatchError:
            refused += 1
            continue
        assert 2 <= len(items) <= batch.MAX_BATCH_COUNT
        assert batch.envelope_size(len(p) for _prev, p in items) == len(data)
        assert all(prev >= -1 for prev, _p in items)
    assert refused > 1000
