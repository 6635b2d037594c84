"""The generic stage process: subscribe → validate → join on seq → call the stage → publish.

One `StageRuntime` per OS process. It owns the zenoh session, a liveliness token
`<prefix>/<v>/alive/<service>`, a diag stream, the bounded `Inbox` (services/inbox.py: one zenoh FIFO
channel per subscribed key, drained by the one main loop; no Python runs per sample on another
thread, decoding and the stage call happen on the main loop, so stage state needs no lock and the
order of work is the seq order), and one `Output` per published key. Stages with subscriptions of
their own (ingest, recorder) declare them with `subscribe`, so their samples too are handled on the
main loop.

Recovery: every `Output` journals what it published and serves it back on its own key (queryable,
`?from=&to=` or `?last=N`). A (re)started stage first subscribes, then asks each upstream output for
its history from the start, feeds it through the same path as live samples (duplicates are dropped by
seq in `SeqJoiner`) and only then declares its liveliness token. Its outputs are recomputed from seq 0
and republished; downstream drops what it already has. Late joiners get the latest value the same way.

Router restart (resync): zenoh drops what is published while the router is away, and a lost sample
at the end of a stream is never followed by one that would reveal the broken chain. So the runtime
resyncs: when its own session reconnects (transport event) and whenever a service of its vehicle
(re)declares its liveliness token (a producer that reconnected or restarted), it re-fetches every
catch-up input from the producer's journal — joined inputs from the seq after the last one consumed,
side inputs from 0 (their handlers drop duplicates) — and calls `StageLogic.resync` for custom
subscriptions (ingest: beliefs and skip markers). Triggers are debounced by `RESYNC_DEBOUNCE_S`.

Input checks: at receive time the codec, the stage guard's `check` (vehicle; sizes once known), the
chain link of a joined input (a sample without one is no part of any chain: rejected) and
`StageLogic.validate`; at consume time, when the joiner releases a seq, the guard's `admit` (the first
message consumed in seq order sets a stream's size reference: `VehicleGuard`, services/common.py).

Skip markers: a seq whose parts the guard refuses at consume time, or whose `process()` raises a
`HiermapError` (e.g. `FrameRejected`), publishes a `Diagnostics` on `<p>/<v>/skip/<stage>`
(journaled like any output), so the ingest can release the credit of a frame that will never get a
belief.

Slices: `_drain_ready` runs `process` on released seqs for at most `SLICE_S` (50 ms), then the loop
drains the inbox and comes back without waiting, so a stage working off a long backlog (verify after
a burst) still takes in what arrives; catch-up and resync process everything at once. A seq held by
a time-dependent `ready` rule (verify's burst gate) is asked again at every tick of the inbox.

Batching under back-pressure: the outputs of every seq released in one `_drain_ready` are staged
(journaled at once, each with its chain link) and flushed at its end, so a stage that finds several
seqs ready publishes them as one batch sample per key (`schemas.batch`; `Output.flush`); at a paced
rate one seq is ready at a time and every sample is plain. The inbox unpacks batches into the same
per-seq items (a bad envelope is rejected whole: diag `rejected.batch`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import zenoh

from hiermap.errors import HiermapError, InputError
from schemas import batch
from services import wire
from services.common import HopTrace, VehicleGuard
from services.diag import Diag, diag_message
from services.inbox import Inbox, Item, sample_items
from services.join import SeqJoiner
from services.journal import BLOCK, RELIABLE, Output, parse_range, query_params
from services.process import install_stop_handlers, parent_alive
from services.session import open_session, zenoh_config
from services.settings import ServiceSettings

__all__ = [
    "BLOCK",
    "RELIABLE",
    "Input",
    "Output",
    "StageLogic",
    "StageRuntime",
    "install_stop_handlers",
    "parent_alive",
    "parse_range",
    "query_params",
]

log = logging.getLogger(__name__)
RESYNC_DEBOUNCE_S = 0.25  # a router restart brings a burst of reconnects and tokens: one resync
RESYNC_CONFIRM_S = 2.0  # the second resync after a burst of triggers
RESYNC_TIMEOUT_S = 10.0  # a resync query that gets no final reply by then is retried (see get_all)
RESYNC_RETRIES = 3
REPAIR_MAX_S = 30.0  # longest wait between two history re-fetches of a chain that stays broken
SLICE_S = 0.05  # longest run of `process` calls before the loop drains its inbox again


@dataclass(frozen=True)
class Input:
    """One subscribed key. `joined` inputs are joined on seq; others go to `on_side` as they arrive."""

    key: str
    message: type
    joined: bool = True
    catch_up: bool = True


class StageLogic:
    """What one stage does; the runtime does everything else. Subclasses override the hooks."""

    name: ClassVar[str] = ""
    # Off the frame -> belief path (nobody waits for its output at once): after a wake-up the loop
    # waits this long before draining, so one wake-up takes a batch instead of one sample and the
    # process does not compete for the CPU at every sample of a frame (settings.batch_s overrides).
    batch_s: ClassVar[float] = 0.0
    # The input guard (vehicle, fixed sizes; services/common.py), used by the runtime: None = none.
    guard: VehicleGuard | None = None

    def inputs(self) -> dict[str, Input]:
        return {}

    def outputs(self) -> dict[str, str]:
        """stream name → key; `process` returns `(stream, message)` pairs."""
        return {}

    def required(self) -> tuple[str, ...]:
        """Joined streams that have a part at every seq (default: every joined input)."""
        return tuple(name for name, spec in self.inputs().items() if spec.joined)

    def ready(self, seq: int, parts: dict[str, Any]) -> bool:
        """Extra release rule beyond "every required part is there" (e.g. an optional part). Asked
        again at every input and, while a seq waits, at every tick of the inbox (50 ms), so it may
        depend on time (verify's `BurstGate`)."""
        return True

    def guard_for(self, stream: str) -> VehicleGuard | None:
        """The guard of one input stream (default `self.guard`, None: unchecked). The runtime calls
        its `check` when a message arrives (vehicle; sizes once the stream has a reference) and its
        `admit` when the message is consumed: a joined part when the joiner releases its seq, just
        before `process`, a side message just before `on_side`. So the size reference is the first
        message consumed in seq order, never a forged one that merely arrived first."""
        return self.guard

    def validate(self, stream: str, msg: Any) -> None:
        """Raise InputError for a decodable message that this stage must not accept (checks of its
        own, after the guard's `check`)."""

    def early_parts(self) -> tuple[str, ...]:
        """Joined streams whose parts suffice for `early` (default none: no early hook)."""
        return ()

    def early(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        """Outputs of `seq` that need only its `early_parts`: called once per seq, in seq order, as
        soon as the seq is next in line and those parts are there (before the rest arrives), and
        always before `process` of the same seq. Published at once."""
        return []

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        return []

    def on_side(self, stream: str, msg: Any) -> list[tuple[str, Any]]:
        return []

    def setup(self, runtime: StageRuntime) -> None:
        """Declare extra queryables etc. (called once the session is open, before catch-up)."""

    def resync(self, runtime: StageRuntime) -> None:
        """Re-fetch what custom subscriptions may have missed (after a reconnect / a new token)."""

    def idle(self, runtime: StageRuntime) -> None:
        """Called from the main loop between batches (update diag counters, housekeeping)."""

    def close(self) -> None:
        """Called once on shutdown, after the loop ended (finish files)."""


class StageRuntime:
    """Runs one `StageLogic` in this process until SIGINT/SIGTERM (or `stop` is set)."""

    def __init__(self, logic: StageLogic, settings: ServiceSettings, keys: Any):
        self.logic = logic
        self.settings = settings
        self.keys = keys
        self.diag = Diag(logic.name, settings.vehicle)
        self.stop = threading.Event()
        self.inbox: Inbox  # created with the session (run)
        self.outputs: dict[str, Output] = {}
        self.session: zenoh.Session | None = None
        self._inputs = logic.inputs()
        self.joiner = SeqJoiner(logic.required(), ready=logic.ready)
        self._recv_time: dict[int, float] = {}
        self._last_diag = 0.0
        self._last_progress = time.monotonic()
        self._last_repair = 0.0
        self._repair_every_s = 1.0  # `_maybe_repair`'s back-off
        self.connected = threading.Event()  # cleared while the router is away
        self._triggers = 0  # resync triggers seen (callback threads) ...
        self._triggers_done = 0  # ... and handled (main loop)
        self._last_trigger = 0.0
        self._own_token = keys.alive(logic.name)
        self.skip_output: Output | None = None
        self.diag.extra.update(reconnects=0, resyncs=0, recovered=0)  # fixed keys: see _on_diag_query
        self.query_timeout_s = settings.catchup_timeout_s  # RESYNC_TIMEOUT_S once the start-up is done
        self._timed_out = False  # a history query ended by its timeout (retry the resync)
        self._retries = 0
        self._confirm_at: float | None = None
        self._gone: set[str] = set()  # liveliness tokens seen going away (zenoh callback thread)
        self.trace = HopTrace.from_env(settings.vehicle, logic.name)  # None unless HIERMAP_TRACE_DIR
        self.batch_s = logic.batch_s if settings.batch_s is None else settings.batch_s
        self._early_parts = logic.early_parts()
        self._early_seq = -1  # last seq whose `early` hook ran

    # ---- lifecycle -------------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        install_stop_handlers(self.stop)

    def run(self) -> None:
        s = self.settings
        conf = zenoh_config(connect=s.connect, config_file=s.zenoh_config)
        with open_session(conf) as session:
            self.session = session
            self.connected.set()
            self._transport_events = session.info.declare_transport_events_listener(self._on_transport)
            self._diag_pub = session.declare_publisher(
                self.keys.diag, congestion_control=zenoh.CongestionControl.DROP
            )
            self._diag_q = session.declare_queryable(self.keys.diag, self._on_diag_query)
            for stream, key in self.logic.outputs().items():
                self.outputs[stream] = Output(session, key, s.history_max, self.connected, s.batch_max)
            if any(spec.joined for spec in self._inputs.values()):
                self.skip_output = Output(
                    session, self.keys.skip(self.logic.name), s.history_max, self.connected, s.batch_max
                )
                self.outputs["skip"] = self.skip_output
            self.inbox = Inbox(session, s.queue_size, self.stop, on_bad_batch=self._bad_batch)
            for stream, spec in self._inputs.items():
                self.inbox.subscribe(stream, spec.key)
            subs = [session.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive)]
            self.logic.setup(self)
            self._catch_up()
            token = session.liveliness().declare_token(self._own_token)
            self.query_timeout_s = min(s.catchup_timeout_s, RESYNC_TIMEOUT_S)
            log.info(
                "%s/%s up (catch-up done, last seq %s)", s.vehicle, self.logic.name, self.joiner.last_seq
            )
            try:
                self._loop()
            finally:
                self.logic.idle(self)
                self.publish_diag()
                self.logic.close()
                if self.trace is not None:
                    self.trace.dump()
                token.undeclare()
                for sub in subs:
                    sub.undeclare()
                self.inbox.close()
        log.info("%s/%s stopped", s.vehicle, self.logic.name)

    # ---- reconnects and resync ------------------------------------------------------------------
    def _on_transport(self, event: Any) -> None:
        """Transport to the router closed (the router died) or opened again (it is back)."""
        if event.kind == zenoh.SampleKind.DELETE:
            self.connected.clear()
            log.warning("%s/%s: lost the router", self.settings.vehicle, self.logic.name)
            return
        self.connected.set()
        self.diag.extra["reconnects"] = self.diag.extra.get("reconnects", 0) + 1
        log.warning(
            "%s/%s: reconnected to router %s", self.settings.vehicle, self.logic.name, event.transport.zid
        )
        self.trigger_resync()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        """A token that comes back (its service restarted, or reconnected after a router restart)
        triggers a resync; one seen for the first time does not (start-up needs none)."""
        key = str(sample.key_expr)
        if key == self._own_token:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            self._gone.add(key)
        elif key in self._gone:
            self._gone.discard(key)
            self.trigger_resync()

    def trigger_resync(self) -> None:
        self._last_trigger = time.monotonic()
        self._triggers += 1

    def _maybe_resync(self) -> None:
        """Resync once the triggers have settled (debounced), and once more `RESYNC_CONFIRM_S` after
        the last one: right after a reconnect a query may come back empty although the producer is
        there (eclipse-zenoh/zenoh#2767). A trigger during a resync runs it again."""
        if not self.connected.is_set():
            return
        now, pending = time.monotonic(), self._triggers
        if pending != self._triggers_done:
            if now - self._last_trigger < RESYNC_DEBOUNCE_S:
                return
            self._triggers_done = pending
            self._confirm_at = self._last_trigger + RESYNC_CONFIRM_S
        elif self._confirm_at is not None and now >= self._confirm_at:
            self._confirm_at = None
        else:
            return
        self.diag.extra["resyncs"] = self.diag.extra.get("resyncs", 0) + 1
        t0 = time.monotonic()
        joiner = self.joiner
        done_default = -1 if joiner.last_seq is None else joiner.last_seq
        for stream, spec in self._inputs.items():
            if not spec.catch_up:
                continue
            first = joiner.chain.get(stream, done_default) + 1 if spec.joined else 0
            self._feed(stream, self.fetch(spec.key, first), recovered=True)
        self._drain_ready(slice_s=None)
        self.logic.resync(self)
        if self._timed_out and self._retries < RESYNC_RETRIES:
            self._retries += 1  # some queryable never finalized the query (seen once in ~20 restarts)
            self.trigger_resync()
        else:
            self._retries = 0
        self._timed_out = False
        seconds = time.monotonic() - t0
        (log.warning if seconds > 2.0 else log.info)(
            "%s/%s: resync %d took %.2f s", self.settings.vehicle, self.logic.name, pending, seconds
        )

    def _feed(self, stream: str, items: list[tuple[bytes, str, int | None]], recovered: bool = False) -> None:
        now = time.monotonic()
        new = sum(self._accept((stream, payload, encoding, prev, now)) for payload, encoding, prev in items)
        if recovered and new:
            self.diag.extra["recovered"] = self.diag.extra.get("recovered", 0) + new
            log.info("%s/%s: recovered %d samples of %s", self.settings.vehicle, self.logic.name, new, stream)

    def subscribe(self, key: str, handler: Any) -> None:
        """A subscription of the stage's own (not an `Input`): `handler(key, payload, encoding, prev)`
        runs on the main loop for each message of `key`, a batch's items one by one (call from
        `setup`)."""
        self.inbox.subscribe(f"custom:{key}", key, handler)

    def get_all(self, selector: str) -> Iterator[zenoh.Sample]:
        """Every reply of every matching queryable (no consolidation), as they stream in. Bounded by
        `catchup_timeout_s` at start-up and `RESYNC_TIMEOUT_S` afterwards; a query that ends by its
        timeout makes the current resync run again (up to `RESYNC_RETRIES` times): after a router
        restart a query was once left without its final reply, which blocked the loop until the
        timeout."""
        assert self.session is not None
        replies = self.session.get(
            selector,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=self.query_timeout_s,
        )
        for reply in replies:
            if reply.ok is not None:
                yield reply.ok
            elif reply.err is not None and reply.err.payload.to_bytes() == b"Timeout":
                self._timed_out = True
                log.warning(
                    "%s/%s: query %s timed out after %.1f s",
                    self.settings.vehicle,
                    self.logic.name,
                    selector,
                    self.query_timeout_s,
                )

    def fetch(self, key: str, first: int = 0) -> list[tuple[bytes, str, int | None]]:
        """History of `key` from seq `first` on, as served by its producer's `Output` (one reply per
        message; a batch reply would be unpacked)."""
        return [item for s in self.get_all(f"{key}?from={first}") for item in self.messages(s, key)]

    def messages(self, sample: zenoh.Sample, what: str) -> list[tuple[bytes, str, int | None]]:
        """(payload, encoding, prev) of each message of a reply or sample (`sample_items`); a bad
        batch envelope is counted and logged like a bad live one, and gives nothing."""
        try:
            return sample_items(sample)
        except batch.BatchError as exc:
            self._bad_batch(what, exc)
            return []

    def _bad_batch(self, stream: str, exc: batch.BatchError) -> None:
        self.diag.received += 1
        self.diag.reject("batch", str(exc), stream)

    def _catch_up(self, first: int = 0, streams: tuple[str, ...] | None = None) -> None:
        """Fetch upstream outputs' history and feed it like live samples (duplicates are dropped)."""
        for stream, spec in self._inputs.items():
            if not spec.catch_up or (streams is not None and stream not in streams):
                continue
            items = self.fetch(spec.key, first)
            if items:
                log.info(
                    "%s/%s catch-up: %d samples of %s from seq %d",
                    self.settings.vehicle,
                    self.logic.name,
                    len(items),
                    spec.key,
                    first,
                )
            self._feed(stream, items, recovered=first > 0)
        self._drain_ready(slice_s=None)  # all it releases before the liveliness token says "up"

    def _maybe_repair(self) -> None:
        """A chain that stays broken (a sample lost before subscriptions matched, a router restart)
        is re-fetched from the producers' history: after 1 s without progress, then, while the
        re-fetches bring nothing (e.g. a forged part whose link names a seq that never existed),
        twice as long each time up to `REPAIR_MAX_S`; progress resets the interval to 1 s."""
        now = time.monotonic()
        if now - self._last_progress < 1.0:
            return
        repeat = self._last_repair > self._last_progress  # a re-fetch since the last progress did not help
        if repeat and now - self._last_repair < self._repair_every_s:
            return
        first = self.joiner.gap()
        if first is None:
            return
        self._repair_every_s = min(2.0 * self._repair_every_s, REPAIR_MAX_S) if repeat else 1.0
        self._last_repair = now
        self.diag.extra["repairs"] = self.diag.extra.get("repairs", 0) + 1
        log.warning(
            "%s/%s: chain broken before seq %s, re-fetching history",
            self.settings.vehicle,
            self.logic.name,
            first,
        )
        self._catch_up(first, self.joiner.required)

    # ---- main loop ---------------------------------------------------------------------------
    def _loop(self) -> None:
        inbox = self.inbox
        woken: Item | None = None  # the sample that ended a wait (first of its channel)
        while not self.stop.is_set():
            items, n = inbox.drain(512)  # what is there, before joining: fewer min() scans
            if woken is not None:
                items.insert(0, woken)
                n += 1
                woken = None
            for item in items:
                self._accept(item)
            # after new input; with none, a seq held by a `ready` rule that depends on time is asked
            # again at each tick, and a slice that ended with more ready goes on without waiting
            more = self._drain_ready() if n or self.joiner.pending else False
            self.logic.idle(self)
            self._maybe_resync()
            if not n:
                self._maybe_repair()
            self._maybe_diag()
            if n or more or self.stop.is_set():
                continue
            woken = inbox.wait(self._wait_stream())
            if self.batch_s:
                self.stop.wait(self.batch_s)

    def _wait_stream(self) -> str | None:
        """The input to block on: a part the oldest pending seq lacks (the first), else (complete
        but held by the `ready` rule) a joined part outside `required`, else the first required
        input. None: the inbox's first channel (stages without joined inputs). The first, not the
        last: the eigenspace decodes and projects a frame (`early`) while segmentation is still
        labelling it on the other core (docs/services.md, "Projection beside segmentation")."""
        joiner = self.joiner
        waiting = joiner.waiting_for()
        if waiting is not None:
            if waiting[1]:
                return waiting[1][0]
            optional = [s for s, spec in self._inputs.items() if spec.joined and s not in joiner.required]
            if optional:
                return optional[0]
        return joiner.required[0] if joiner.required else None

    def _accept(self, item: Item) -> bool:
        """Validate one sample and hand it to the joiner (or `on_side`); True when it was new."""
        stream, payload, encoding, prev, t_recv = item
        spec = self._inputs[stream]
        self.diag.received += 1
        try:
            msg = wire.decode(payload, encoding, spec.message)
            guard = self.logic.guard_for(stream)
            if guard is not None:
                guard.check(stream, msg)
            if spec.joined and prev is None:  # such a part would be released whatever came before it
                raise wire.Invalid(
                    f"{stream} seq={msg.seq}: no chain link (the sample's attachment: the seq its producer "
                    "published before on the key, -1 first); publish through services.journal.Output"
                )
            self.logic.validate(stream, msg)
            if guard is not None and not spec.joined:
                guard.admit(stream, msg)  # a side message is consumed now: arrival order is its order
        except wire.WrongSchema as exc:
            self.diag.reject("schema", str(exc), stream)
            return False
        except InputError as exc:
            self.diag.reject("invalid" if isinstance(exc, wire.Invalid) else "decode", str(exc), stream)
            return False
        if not spec.joined:
            self._publish_all(self._call(self.logic.on_side, stream, msg))
            return True
        seq = int(msg.seq)
        if self.joiner.add(stream, seq, msg, prev):
            self._recv_time.setdefault(seq, t_recv)
            if self.trace is not None:
                self.trace.mark(f"recv:{stream}", seq, t_recv)
            return True
        return False

    def _drain_ready(self, slice_s: float | None = SLICE_S) -> bool:
        """Process the seqs the joiner releases, in order, for at most `slice_s` (None: all); True
        when it stopped at the slice's end (more may be ready): the loop then drains its inbox and
        comes back without waiting, so a stage with a long backlog (verify) still sees what arrives."""
        trace = self.trace
        end = time.monotonic() + slice_s if slice_s is not None else float("inf")
        more = False
        for seq, parts in self.joiner.pop_ready():
            if trace is not None:
                trace.mark("p0", seq)
            if self._early_parts and seq > self._early_seq:
                self._early(seq, parts)
            outs = self._process(seq, parts)
            if trace is not None:
                trace.mark("p1", seq)
            self._publish_all(outs, flush=False)
            self.diag.processed += 1
            self.diag.last_seq = seq
            now = self._last_progress = time.monotonic()
            t0 = self._recv_time.pop(seq, None)
            if t0 is not None:
                self.diag.latency_ms.append((now - t0) * 1e3)
            if now > end:
                more = True
                break
        head = self.joiner.head() if self._early_parts else None
        if head is not None and head[0] > self._early_seq and all(x in head[1] for x in self._early_parts):
            self._early(*head)  # the next seq in line, before its other parts arrive
        self.flush()
        return more

    def _early(self, seq: int, parts: dict[str, Any]) -> None:
        """Run the stage's `early` hook on the next seq in line (once). Its parts are compared with
        the guards' size references first; a refused or failing seq gets no early output (and
        `_process` skips it when it is released)."""
        self._early_seq = seq
        try:
            for stream in self._early_parts:
                guard = self.logic.guard_for(stream)
                if guard is not None:
                    guard.compare(stream, parts[stream])
        except InputError:
            return  # counted when the seq is consumed (`_process`)
        trace = self.trace
        if trace is not None:
            trace.mark("e0", seq)
        outs = self._call(self.logic.early, seq, parts)
        if trace is not None:
            trace.mark("e1", seq)
        self._publish_all(outs, flush=False)

    def _process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        """Admit the parts of a released seq (the guards' consume-time check: the first part consumed
        on a stream sets its size reference) and run the stage on them. A refused part is counted
        (`invalid`); an optional one (outside `required`, e.g. bayes' model) is dropped and the seq
        runs without it if the `ready` rule still holds, else the seq is skipped — as is a seq whose
        `process` raises a `HiermapError` (`stage`) — and a skip marker is published."""
        unset: list[tuple[VehicleGuard, str, Any]] = []  # parts of streams with no reference yet
        refused: set[str] = set()
        for stream, msg in parts.items():  # compare first, then set: a skipped seq sets nothing
            guard = self.logic.guard_for(stream)
            if guard is None:
                continue
            try:
                if not guard.compare(stream, msg):
                    unset.append((guard, stream, msg))
            except InputError as exc:
                self.diag.reject("invalid", str(exc), stream)
                refused.add(stream)
        if refused:
            parts = {stream: msg for stream, msg in parts.items() if stream not in refused}
            if refused & set(self.joiner.required) or not self.logic.ready(seq, parts):
                self._publish_skip(seq, parts, "invalid")
                return []
        for guard, stream, msg in unset:  # never a refused stream (its compare raised)
            guard.admit(stream, msg)
        try:
            return self.logic.process(seq, parts)
        except HiermapError as exc:
            self.diag.reject("stage", f"{type(exc).__name__}: {exc}", str(seq))
            self._publish_skip(seq, parts, "stage")
            return []

    def flush(self) -> None:
        """Send what the outputs staged (one sample or batch per key), skip markers last."""
        for out in self.outputs.values():
            out.flush()

    def _call(self, fn: Any, *args: Any) -> list[tuple[str, Any]]:
        try:
            return fn(*args)
        except HiermapError as exc:
            self.diag.reject("stage", f"{type(exc).__name__}: {exc}", str(args[0]))
            return []

    def _publish_skip(self, seq: int, parts: dict[str, Any], reason: str) -> None:
        """Say that `seq` is dropped here (it gets no output): the ingest releases its credit."""
        if self.skip_output is None:
            return
        from schemas.messages import Diagnostics

        stamp = next((float(p.stamp_s) for p in parts.values() if hasattr(p, "stamp_s")), 0.0)
        marker = Diagnostics(
            vehicle=self.settings.vehicle,
            service=self.logic.name,
            seq=seq,
            stamp_s=stamp,
            rejected={reason: 1},
        )
        payload, encoding = wire.encode(marker)
        self.skip_output.stage(seq, payload, encoding)  # flushed at the end of the drain

    def _publish_all(self, outs: list[tuple[str, Any]], flush: bool = True) -> None:
        """Journal and publish `outs`; `flush=False` stages them for the next `flush` (one batch per
        key for every seq of a drain)."""
        for stream, msg in outs:
            payload, encoding = wire.encode(msg)
            seq = int(getattr(msg, "seq", 0))
            out = self.outputs[stream]
            if flush:
                out.put(seq, payload, encoding)
            else:
                out.stage(seq, payload, encoding)
            if self.trace is not None:
                self.trace.mark(f"put:{stream}", seq)

    # ---- diagnostics ---------------------------------------------------------------------------
    def _maybe_diag(self) -> None:
        now = time.monotonic()
        if now - self._last_diag >= self.settings.diag_period_s:
            self.publish_diag()
            if not parent_alive(self.settings.parent_pid):
                log.warning(
                    "%s/%s: parent process %s is gone, stopping",
                    self.settings.vehicle,
                    self.logic.name,
                    self.settings.parent_pid,
                )
                self.stop.set()

    def diag_message(self) -> Any:
        if getattr(self, "inbox", None) is not None and self.inbox.batches:
            self.diag.extra["batches_received"] = self.inbox.batches
        for stream, out in self.outputs.items():
            if out.published_offline:
                self.diag.extra[f"published_offline_{stream}"] = out.published_offline
        return diag_message(self.diag, self.joiner, self.outputs)

    def publish_diag(self) -> None:
        self._last_diag = time.monotonic()
        try:
            payload, encoding = wire.encode(self.diag_message())
            self._diag_pub.put(payload, encoding=encoding)
        except Exception as exc:  # diag must never take the service down
            log.warning("diag publish failed: %s", exc)

    def _on_diag_query(self, query: zenoh.Query) -> None:
        """Answer with the counters now. This runs on a zenoh thread while the main loop updates
        them: copying a dict or deque that grows meanwhile raises RuntimeError (the querier would
        get no reply at all). So retry, and always answer."""
        for _ in range(5):
            try:
                payload, encoding = wire.encode(self.diag_message())
                break
            except RuntimeError:
                continue
        else:
            query.reply_err(f"{self.logic.name}: counters busy, ask again")
            return
        query.reply(self.keys.diag, payload, encoding=encoding)
