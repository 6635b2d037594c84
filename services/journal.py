"""Journaled outputs: what a stage publishes, it keeps and serves back (catch-up, late joiners).

`Output` is a reliable `CongestionControl.BLOCK` publisher on one key that journals every message
(`history_max` seqs in memory) and answers queries on the same key: `?from=<seq>;to=<seq>` (range,
inclusive), `?last=N`, and a plain `get` = the latest value. Each sample carries, as its attachment,
the previous seq published on that key (`-1` first): the chain `SeqJoiner` uses to detect losses
and drops. Zenoh separates selector parameters with ';' (`&` is accepted too). A put made while
the router is away is dropped by zenoh but stays in the journal (counted as `published_offline`);
consumers fetch it back when they resync. Batching (`stage` + `flush`, `schemas.batch`): messages
staged between two flushes go out as one batch sample (or as a plain sample when there is one),
each journaled at once with its own chain link; queries still answer per seq. `Watermarks`
follows those chains on the consumer side (per key, the newest seq held without a gap), so a
resync can ask each key only for what is after it.
"""

from __future__ import annotations

import re
import threading

import zenoh

from hiermap.errors import InputError
from schemas import batch

BLOCK = zenoh.CongestionControl.BLOCK
RELIABLE = zenoh.Reliability.RELIABLE


def prev_of(sample: zenoh.Sample) -> int | None:
    """The chain link of a sample (its attachment); None when absent or not an integer."""
    att = sample.attachment
    if att is None:
        return None
    try:
        return int(att.to_bytes())
    except ValueError:
        return None


class Watermarks:
    """Per key, the newest seq up to which a consumer holds the key's chain unbroken (each sample's
    `prev` link, see `Output.put`; -1 = nothing yet). A sample beyond a gap is remembered and linked
    once the gap is filled. A consumer that lost samples re-fetches `key?from=<mark + 1>`."""

    def __init__(self) -> None:
        self.marks: dict[str, int] = {}
        self._beyond: dict[str, dict[int, int]] = {}  # key -> prev -> seq of samples after a gap

    def __bool__(self) -> bool:
        return bool(self.marks)

    def get(self, key: str) -> int:
        return self.marks.get(key, -1)

    def add(self, key: str, seq: int, prev: int) -> None:
        """Record a held sample `seq` of `key` whose producer published `prev` before it."""
        done = self.marks.get(key, -1)
        if prev == done:
            beyond = self._beyond.get(key)
            while beyond and seq in beyond:
                seq = beyond.pop(seq)
            self.marks[key] = seq
        elif seq > done:
            self._beyond.setdefault(key, {})[prev] = seq


def query_params(query: zenoh.Query) -> dict[str, str]:
    """Selector parameters as a dict. Zenoh separates them with ';' (`?key=belief;from=3`); '&' is
    accepted as well, so the URL-like `?key=belief&from=3` means the same."""
    out: dict[str, str] = {}
    for item in re.split(r"[;&]", str(query.parameters)):
        if item:
            name, _, value = item.partition("=")
            out[name.strip()] = value.strip()
    return out


def parse_range(params: dict[str, str]) -> tuple[int | None, int | None, int | None]:
    """`from`, `to` (inclusive seqs) and `last` (N newest seqs) of a history selector."""

    def get_int(name: str) -> int | None:
        raw = params.get(name)
        if raw in (None, ""):
            return None
        try:
            return int(raw)
        except ValueError:
            raise InputError(f"query parameter {name}={raw!r} is not an integer seq") from None

    return get_int("from"), get_int("to"), get_int("last")


class Output:
    """A reliable BLOCK publisher that journals what it sends and answers history/latest queries."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        history_max: int,
        connected: threading.Event | None = None,
        batch_max: int = batch.MAX_BATCH_COUNT,
    ):
        self.key = key
        self.connected = connected  # cleared while the router is away (services/stage.py)
        self.published_offline = 0  # puts made with no router: dropped by zenoh, kept in the journal
        self.history_max = history_max
        self._journal: dict[int, list[tuple[bytes, str, bytes]]] = {}
        self._lock = threading.Lock()
        self._prev = -1
        self._pub = session.declare_publisher(key, congestion_control=BLOCK, reliability=RELIABLE)
        self._queryable = session.declare_queryable(key, self._on_query, complete=True)
        self.published = 0
        self.batches = 0  # batch samples sent (each holds 2..MAX_BATCH_COUNT messages)
        self.batch_max = max(1, min(batch_max, batch.MAX_BATCH_COUNT))  # messages per batch sample
        self._staged: list[tuple[int, bytes, bytes]] = []  # prev, payload, attachment (see `stage`)
        self._staged_encoding = ""
        self._staged_bytes = 0

    def put(self, seq: int, payload: bytes, encoding: str) -> None:
        """Publish one message of `seq` now (with whatever was staged before it); its attachment is
        the previous seq sent on this key (the chain)."""
        self.stage(seq, payload, encoding)
        self.flush()

    def stage(self, seq: int, payload: bytes, encoding: str) -> None:
        """Journal one message of `seq` (chain link = the previous seq on this key) and hold it for the
        next `flush`, which sends everything held as one batch. Call `flush` before anything that
        waits (the receivers see the messages only then)."""
        with self._lock:
            if seq not in self._journal and self._journal and seq < next(reversed(self._journal)):
                raise InputError(f"{self.key}: seq {seq} published after {next(reversed(self._journal))}")
            if seq not in self._journal and self._journal:
                self._prev = next(reversed(self._journal))
            attachment = str(self._prev).encode()
            self._journal.setdefault(seq, []).append((payload, encoding, attachment))
            while len(self._journal) > self.history_max:
                del self._journal[next(iter(self._journal))]
        staged = self._staged
        if staged and (
            encoding != self._staged_encoding
            or len(staged) >= self.batch_max
            or self._staged_bytes + len(payload) + 12 > batch.MAX_BATCH_BYTES
        ):
            self.flush()
            staged = self._staged
        if not staged:
            self._staged_encoding = encoding
            self._staged_bytes = 8
        staged.append((self._prev, payload, attachment))
        self._staged_bytes += len(payload) + 12

    def flush(self) -> None:
        """Send what `stage` held: one plain sample for one message, else one batch sample (`stage`
        flushes before `batch_max` messages or `MAX_BATCH_BYTES` are exceeded; a message too big for a
        batch goes plain)."""
        staged = self._staged
        if not staged:
            return
        items, self._staged = staged, []
        encoding = self._staged_encoding
        benc = batch.batch_encoding(encoding)
        if len(items) == 1 or benc is None or self._staged_bytes > batch.MAX_BATCH_BYTES:
            for _prev, payload, attachment in items:
                self._send(payload, encoding, attachment, 1)
            return
        envelope = batch.pack([(prev, payload) for prev, payload, _att in items])
        self._send(envelope, benc, items[0][2], len(items))
        self.batches += 1

    def _send(self, payload: bytes, encoding: str, attachment: bytes, count: int) -> None:
        self._pub.put(payload, encoding=encoding, attachment=attachment)
        self.published += count
        if self.connected is not None and not self.connected.is_set():
            self.published_offline += count

    def select(
        self, first: int | None, last_seq: int | None, newest: int | None
    ) -> list[tuple[bytes, str, bytes]]:
        with self._lock:
            seqs = [
                s
                for s in self._journal
                if (first is None or s >= first) and (last_seq is None or s <= last_seq)
            ]
            if newest is not None:
                seqs = seqs[-newest:] if newest > 0 else []
            return [item for s in seqs for item in self._journal[s]]

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            first, last_seq, newest = parse_range(query_params(query))
        except InputError as exc:
            query.reply_err(str(exc))
            return
        if first is None and last_seq is None and newest is None:
            newest = 1  # a plain get is a latest-value query
        for payload, encoding, attachment in self.select(first, last_seq, newest):
            query.reply(self.key, payload, encoding=encoding, attachment=attachment)
