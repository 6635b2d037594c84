"""`SeqJoiner`: join several input streams on `seq` and release them strictly in seq order.

The determinism rule of the dataflow (architecture.md): a stage never depends on arrival timing.
Every published sample carries, as its Zenoh attachment, the seq its publisher sent before on the
same key (`prev`, -1 for the first): the stream is a linked chain, so gaps in the numbering are
fine and a lost or not-yet-arrived sample is *detected* (a part whose `prev` is not the last
released seq) instead of silently skipped. The smallest pending seq is released when every required
stream has its part there with an unbroken chain and the stage's `ready` rule agrees (e.g. "the
model at that seq, when the eigenframe says a rebuild happened"). A stalled chain is repaired by the
runtime with a history query (`gap()` says from where). `head()` shows the next seq in line before
it is complete (the eigenspace projects a frame before its label arrives).

Duplicates (a restarted upstream republishing from seq 0, or a history reply overlapping the live
stream) are dropped: anything at or below the last released seq, or a second copy of a part that is
already pending. Memory is bounded by the flow-control window upstream plus `max_pending`.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator
from typing import Any

from hiermap.errors import InputError

Parts = dict[str, Any]
ReadyRule = Callable[[int, Parts], bool]


class JoinOverflow(InputError):
    """Too many seqs wait for a missing part: an upstream stage is not delivering."""


class SeqJoiner:
    """Collect parts per seq; `pop_ready()` yields `(seq, parts)` in increasing seq order."""

    def __init__(self, required: tuple[str, ...], ready: ReadyRule | None = None, max_pending: int = 100_000):
        self.required = required
        self._ready = ready or (lambda seq, parts: True)
        self.max_pending = max_pending
        self.pending: dict[int, Parts] = {}
        self._heap: list[int] = []  # the pending seqs (and consumed ones, dropped lazily): `_oldest`
        self.prevs: dict[int, dict[str, int | None]] = {}
        self._held: dict[str, int] = {}  # per stream: pending seqs holding a part of it (`_skipped`)
        self.chain: dict[str, int] = {}  # per required stream: last seq consumed (released or skipped)
        self.last_seq: int | None = None  # last released seq
        self.duplicates = 0
        self.skipped = 0

    def add(self, stream: str, seq: int, msg: Any, prev: int | None = None) -> bool:
        """Add one part; returns False (and counts a duplicate) when it is already known or done."""
        if seq <= self.chain.get(stream, -1) or (self.last_seq is not None and seq <= self.last_seq):
            self.duplicates += 1
            return False
        parts = self.pending.get(seq)
        if parts is None:
            parts = self.pending[seq] = {}
            heapq.heappush(self._heap, seq)
        if stream in parts:
            self.duplicates += 1
            return False
        if len(self.pending) > self.max_pending:
            oldest = self._oldest()
            raise JoinOverflow(
                f"{len(self.pending)} seqs pending (oldest {oldest} waits for "
                f"{[r for r in self.required if r not in self.pending[oldest]]}); "
                "raise max_pending or check that every upstream stage is running"
            )
        parts[stream] = msg
        self._held[stream] = self._held.get(stream, 0) + 1
        self.prevs.setdefault(seq, {})[stream] = prev
        return True

    def _oldest(self) -> int:
        """The smallest pending seq (there is one), in O(log n): a catch-up feeds a whole history
        before the first release, and `min(self.pending)` at every release was quadratic (30,000
        seqs: 9.4 s)."""
        heap, pending = self._heap, self.pending
        while heap[0] not in pending:
            heapq.heappop(heap)
        return heap[0]

    def _linked(self, seq: int) -> bool:
        prevs = self.prevs.get(seq, {})
        return all(
            prevs.get(r) is None or prevs[r] == self.chain.get(r, -1) for r in self.required if r in prevs
        )

    def _skipped(self, seq: int, parts: Parts) -> bool:
        """True when a required stream's chain jumps over `seq`: its producer dropped (rejected) it,
        as the offline pipeline drops a rejected frame in every later stage too."""
        missing = [r for r in self.required if r not in parts]
        if not missing:
            return False
        held = self._held
        if not any(held.get(r) for r in missing):
            return False  # no pending seq has a part of a missing stream: none can jump over `seq`
        for later, prevs in self.prevs.items():
            if later > seq:
                for r in missing:
                    p = prevs.get(r)
                    if p is not None and p < seq:
                        return True
        return False

    def _consume(self, seq: int) -> Parts:
        parts = self.pending.pop(seq)
        self.prevs.pop(seq, None)
        held = self._held
        for stream in parts:
            held[stream] -= 1
        for r in self.required:
            if r in parts:
                self.chain[r] = seq
        return parts

    def pop_ready(self) -> Iterator[tuple[int, Parts]]:
        """Release complete seqs, smallest first; stop at the first incomplete one."""
        while self.pending:
            seq = self._oldest()
            parts = self.pending[seq]
            if not self._linked(seq):
                return
            if self._skipped(seq, parts):
                self._consume(seq)
                self.skipped += 1
                continue
            if not (all(r in parts for r in self.required) and self._ready(seq, parts)):
                return
            self._consume(seq)
            self.last_seq = seq
            yield seq, parts

    def head(self) -> tuple[int, Parts] | None:
        """The oldest pending seq while it is still incomplete but next in line (every earlier seq
        consumed, its chain unbroken, not skipped), for a stage's `early` hook; None otherwise."""
        if not self.pending:
            return None
        seq = self._oldest()
        parts = self.pending[seq]
        if not self._linked(seq) or self._skipped(seq, parts):
            return None
        return seq, parts

    def gap(self) -> int | None:
        """Where to re-fetch history from when the oldest pending seq has a broken chain (a part whose
        `prev` is not the last seq consumed on its stream: something was lost); None otherwise."""
        if not self.pending:
            return None
        seq = self._oldest()
        if self._linked(seq):
            return None
        return min((self.chain.get(r, -1) for r in self.required), default=-1) + 1

    def waiting_for(self) -> tuple[int, list[str]] | None:
        """The oldest pending seq and the parts it still lacks (for diagnostics)."""
        if not self.pending:
            return None
        seq = self._oldest()
        return seq, [r for r in self.required if r not in self.pending[seq]]
