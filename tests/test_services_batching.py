"""`services.journal.Output` batching without zenoh (a recording stand-in for the session): what
`stage` + `flush` put on the wire — one plain sample for one message, batch samples split at the
count cap and at the byte cap, a message too big for a batch alone and plain, a flush when the
encoding changes — while the journal keeps one entry per seq with its chain link."""

from __future__ import annotations

from typing import Any

from schemas import batch
from services.journal import Output

ENC = "application/octet-stream;hiermap.Label/1"


class _Pub:
    def __init__(self, sent: list[tuple[bytes, str, bytes]]):
        self.sent = sent

    def put(self, payload: bytes, encoding: str, attachment: bytes) -> None:
        self.sent.append((payload, encoding, attachment))


class _Session:
    def __init__(self) -> None:
        self.sent: list[tuple[bytes, str, bytes]] = []

    def declare_publisher(self, key: str, **_kw: Any) -> _Pub:
        return _Pub(self.sent)

    def declare_queryable(self, key: str, handler: Any, **_kw: Any) -> object:
        return object()


def _messages(sent: list[tuple[bytes, str, bytes]]) -> list[tuple[bytes, int]]:
    """(payload, prev) of every message on the wire, batches unpacked, in order."""
    out = []
    for payload, encoding, attachment in sent:
        if batch.is_batch(encoding):
            assert batch.item_encoding(encoding) == ENC
            items = batch.unpack(payload)
            assert int(attachment) == items[0][0]
            out += [(p, prev) for prev, p in items]
        else:
            assert encoding == ENC
            out.append((payload, int(attachment)))
    return out


def test_one_message_is_plain_and_a_run_splits_at_the_count_cap() -> None:
    s = _Session()
    out = Output(s, "t/x", 1000, batch_max=8)  # type: ignore[arg-type]
    out.put(0, b"message-0", ENC)
    assert s.sent == [(b"message-0", ENC, b"-1")]
    for seq in range(1, 21):
        out.stage(seq, f"message-{seq}".encode(), ENC)
    out.flush()
    kinds = [batch.is_batch(e) for _p, e, _a in s.sent]
    assert kinds == [False, True, True, True] and out.batches == 3  # 8 + 8 + 4
    assert [len(batch.unpack(p)) for p, e, _a in s.sent[1:]] == [8, 8, 4]
    msgs = _messages(s.sent)
    assert msgs == [(f"message-{i}".encode(), i - 1) for i in range(21)]
    assert out.published == 21
    links = [item[2] for seq in range(21) for item in out._journal[seq]]  # the journal: per seq
    assert links == [str(i - 1).encode() for i in range(21)]


def test_byte_cap_and_big_messages_and_encoding_changes() -> None:
    s = _Session()
    out = Output(s, "t/x", 1000)  # type: ignore[arg-type]
    third = b"HMW1" + bytes(batch.MAX_BATCH_BYTES // 3)
    big = b"HMW1" + bytes(batch.MAX_BATCH_BYTES)
    for seq, payload in enumerate([third, third, third, big, third]):
        out.stage(seq, payload, ENC)
    out.stage(5, b"other-encoding", "text/plain")  # not batchable, and a new encoding: flushes first
    out.flush()
    assert all(len(p) <= batch.MAX_BATCH_BYTES or not batch.is_batch(e) for p, e, _a in s.sent)
    shapes = [(batch.is_batch(e), len(batch.unpack(p)) if batch.is_batch(e) else len(p))
              for p, e, _a in s.sent]
    assert shapes == [(True, 2), (False, len(third)), (False, len(big)), (False, len(third)), (False, 14)]
    assert [a for _p, _e, a in s.sent] == [b"-1", b"1", b"2", b"3", b"4"]
    assert s.sent[-1][1] == "text/plain"
    assert out.published == 6 and out.batches == 1
    assert sorted(out._journal) == [0, 1, 2, 3, 4, 5]


def test_batch_max_one_sends_every_message_plain() -> None:
    s = _Session()
    out = Output(s, "t/x", 1000, batch_max=1)  # type: ignore[arg-type]
    for seq in range(5):
        out.stage(seq, f"message-{seq}".encode(), ENC)
    out.flush()
    assert [e for _p, e, _a in s.sent] == [ENC] * 5 and out.batches == 0
    assert _messages(s.sent) == [(f"message-{i}".encode(), i - 1) for i in range(5)]
