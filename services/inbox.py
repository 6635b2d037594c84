"""`Inbox`: every key a stage subscribes to, received through zenoh FIFO channels that its one main
loop drains; no Python code runs per sample on another thread.

Why: a callback subscriber of zenoh-python runs each sample on a helper thread (an `indirect`
callback) that takes the GIL, copies the sample and hands it to the main loop through a
`queue.Queue`: two thread wake-ups and two GIL hand-overs per sample, in every process, for each
of the ~16 deliveries of one frame through the pipeline. A `FifoChannel` is filled by zenoh's own
receive thread without the GIL and read here with `try_recv`. Measured with one subscriber process
behind the loopback router (1 KB samples; CPU of the whole process per sample): 85-90 → 60-70 µs at
1,000 samples/s, 9-11 → 4 µs in bursts (docs/services.md, "pipeline bench").

Waiting. Zenoh's `recv()` blocks on one channel and has no timeout. `drain` never blocks; when it
returns nothing the loop calls `wait(stream)`: block on the channel of the part it needs next. A
waker thread wakes it every `tick_s` (the loop's housekeeping: diag, repair, resync; the stop
flag), or at once on `wake()`, with a **poke**: an empty sample put on the blocked channel's key
with `allowed_destination=SESSION_LOCAL` (it goes to this session's subscribers only, never to the
network) and the encoding `POKE`. `drain` drops as many pokes as the waker has sent; a sample that
only looks like a poke (from the network) beyond that count is handed on and rejected by the
stage's validation like any bad input.

Back-pressure: each channel holds at most `capacity` samples; a full channel blocks zenoh's
receive thread (then TCP, then the publisher's BLOCK congestion control) until the loop drains it,
as a full queue did before. A full channel other than the one waited on cannot dead-lock the loop:
a poke is delivered by the poking thread itself (local), so the next tick wakes the loop and it
drains every channel. Locally produced items (a reply fetched in `setup`) go through `put`.

Batches (`schemas.batch`): a sample whose encoding is a batch envelope is unpacked here into its
per-seq items (each with its own chain link), in order, so the runtime, the joiner and custom
handlers see exactly what plain samples give. An envelope that is not well formed is rejected
whole: `on_bad_batch(stream, error)` (the runtime counts it as diag `rejected.batch` and logs the
reason); none of its items is handed on.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from schemas import batch
from services.journal import prev_of

POKE = "hiermap/poke"
LOCAL = zenoh.Locality.SESSION_LOCAL
Item = tuple[str, bytes, str, "int | None", float]  # stream, payload, encoding, prev seq, receive time
Handler = Callable[[str, bytes, str, "int | None"], Any]  # key, payload, encoding, prev seq
BadBatch = Callable[[str, batch.BatchError], Any]


def sample_items(sample: zenoh.Sample) -> list[tuple[bytes, str, int | None]]:
    """(payload, encoding, prev) of each message a sample carries: itself, or a batch's items in
    order. Raises `schemas.batch.BatchError` for a bad envelope (for subscribers outside an Inbox)."""
    encoding = str(sample.encoding)
    payload = sample.payload.to_bytes()
    if not batch.is_batch(encoding):
        return [(payload, encoding, prev_of(sample))]
    enc = batch.item_encoding(encoding)
    return [(item, enc, prev) for prev, item in batch.unpack(payload)]


class Inbox:
    """FIFO channels by stream name, drained in turns by the one main loop (see the module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        capacity: int,
        stop: threading.Event,
        tick_s: float = 0.05,
        on_bad_batch: BadBatch | None = None,
    ):
        self.session = session
        self.on_bad_batch = on_bad_batch
        self.batches = 0  # batch samples unpacked
        self.capacity = capacity
        self.stop = stop
        self.tick_s = tick_s
        self.streams: list[tuple[str, str, Any, Handler | None]] = []  # stream, key, subscriber, handler
        self._by_stream: dict[str, tuple[str, Any, Handler | None]] = {}  # stream -> key, subscriber, handler
        self.local: collections.deque[Item] = collections.deque()
        self.blocked_on: str | None = None  # key of the channel the loop blocks on (waker reads it)
        self.pokes_sent = 0  # by the waker (one thread writes it)
        self.pokes_seen = 0  # by the loop
        self._kick = threading.Event()
        self._waker: threading.Thread | None = None

    def subscribe(self, stream: str, key: str, handler: Handler | None = None) -> None:
        """A FIFO channel on `key`. Its samples come out of `drain` as `Item`s of `stream`, or, with a
        `handler`, are passed to `handler(key, payload, encoding, prev)` on the loop's thread (custom
        subscriptions), once per message (a batch's items one by one)."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(self.capacity))
        self.streams.append((stream, key, sub, handler))
        self._by_stream[stream] = (key, sub, handler)

    def put(self, item: Item) -> None:
        """An item produced in this process (e.g. a reply fetched in `setup`); drained first."""
        self.local.append(item)

    def _is_poke(self, sample: zenoh.Sample, encoding: str) -> bool:
        """One of the waker's pokes (counted): a poke beyond the count sent is handed on as input."""
        if encoding != POKE or self.pokes_seen >= self.pokes_sent or len(sample.payload):
            return False
        self.pokes_seen += 1
        return True

    def drain(self, budget: int = 512) -> tuple[list[Item], int]:
        """Up to `budget` samples, taking turns over the channels: (items, samples taken). Samples of
        a custom subscription are passed to its handler here, not returned. Never blocks."""
        out: list[Item] = []
        local = self.local
        while local and len(out) < budget:
            out.append(local.popleft())
        active = list(self.streams)
        n = len(out)
        while active and n < budget:
            still = []
            for entry in active:
                stream, _key, sub, handler = entry
                sample = sub.try_recv()
                if sample is None:
                    continue
                still.append(entry)
                encoding = str(sample.encoding)
                if self._is_poke(sample, encoding):
                    continue
                n += self._take(stream, sample, encoding, handler, out)
            active = still
        return out, n

    def wait(self, stream: str | None) -> Item | None:
        """Block until a sample arrives on `stream` (or the first channel), a poke, or one tick when
        there is no channel. Returns the sample as an Item (None for a poke or a handled sample)."""
        if self.local:
            return None
        entry = self._by_stream.get(stream) if stream is not None else None
        if entry is None:
            if not self.streams:
                self.stop.wait(self.tick_s)
                return None
            stream = self.streams[0][0]
            entry = self._by_stream[stream]
        key, sub, handler = entry
        self._start_waker()
        self.blocked_on = key
        try:
            if self.stop.is_set():
                return None
            sample = sub.recv()
        finally:
            self.blocked_on = None
        encoding = str(sample.encoding)
        if self._is_poke(sample, encoding):
            return None
        out: list[Item] = []
        self._take(stream, sample, encoding, handler, out)
        if len(out) > 1:
            self.local.extend(out[1:])  # the rest of a batch: drained first, in order
        return out[0] if out else None

    def _take(
        self, stream: str, sample: zenoh.Sample, encoding: str, handler: Handler | None, out: list[Item]
    ) -> int:
        """Hand on the messages of one sample (a batch's items in order); returns how many."""
        try:
            items = sample_items(sample)
        except batch.BatchError as exc:
            if self.on_bad_batch is not None:
                self.on_bad_batch(stream, exc)
            return 1
        if batch.is_batch(encoding):
            self.batches += 1
        if handler is not None:
            key = str(sample.key_expr)
            for payload, enc, prev in items:
                handler(key, payload, enc, prev)
        else:
            now = time.monotonic()
            out.extend((stream, payload, enc, prev, now) for payload, enc, prev in items)
        return len(items)

    def wake(self) -> None:
        """Wake a blocked loop now (stop, a resync trigger) instead of at the next tick."""
        self._kick.set()

    def _start_waker(self) -> None:
        if self._waker is None:
            self._waker = threading.Thread(target=self._wake_loop, name="inbox-waker", daemon=True)
            self._waker.start()

    def _wake_loop(self) -> None:
        while True:
            self._kick.wait(self.tick_s)
            self._kick.clear()
            key = self.blocked_on
            if key is not None:
                self.pokes_sent += 1
                try:
                    self.session.put(key, b"", encoding=POKE, allowed_destination=LOCAL)
                except Exception:  # the session is closing: the loop is stopping anyway
                    return
            if self.stop.is_set() and key is None:
                return

    def close(self) -> None:
        """Stop the waker and undeclare the channels; call before the session closes: a poke still
        being put while the session closes makes the close fail ("Already borrowed") and the
        process hang on its callback threads at exit."""
        self.stop.set()
        self._kick.set()
        if self._waker is not None:
            self._waker.join(10.0)
        for _stream, _key, sub, _handler in self.streams:
            sub.undeclare()
        self.streams.clear()
        self._by_stream.clear()
