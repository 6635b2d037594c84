"""Ingest service: replays an MCAP recording onto `<p>/<v>/frame` with flow control.

Pace: `--rate 1` is real time (frame stamps), `--rate 4` four times faster, `--rate max` as fast as
the pipeline accepts, `--hz 75` a fixed frame rate. Flow control is a credit window: at most
`--window` frames may be published beyond the newest belief the bayes stage has sent back, so every
queue downstream stays bounded and nothing is dropped (back-pressure, not loss). End-to-end latency
(frame publish → belief received, same clock) is measured here and reported in the diag stream.
A frame is acknowledged by its belief or by a skip marker (`<p>/<v>/skip/<stage>`) from a stage on
the frame → belief path that dropped it (the segmenter rejected it): such a frame never gets a belief,
and without the marker `--window` consecutive rejected frames would stall the replay. After every
frame is acknowledged the diag counter `done` becomes 1; the process keeps serving the frame history
(catch-up of restarted stages) until it is stopped. Frames that no stage could accept (invalid on the
wire, another beam count, a seq out of order) are dropped at load time (`wire_frames`, diag
`dropped_frames`). On a reconnect to the router, or when a service
(re)appears, it asks again for the newest belief and the skip markers (what it may have missed).

A restarted ingest replays the recording from its start; downstream drops the seqs it already has.
"""

from __future__ import annotations

import bisect
import logging
import threading
import time
from typing import Any

import zenoh
from pydantic import Field, field_validator

from hiermap.errors import InputError
from schemas import codec
from schemas import messages as m
from services import wire
from services.common import HopTrace
from services.settings import ServiceSettings
from services.stage import StageLogic, StageRuntime

log = logging.getLogger(__name__)
BELIEF_PATH = ("segmentation", "eigenspace", "bayes")  # a seq one of these drops never gets a belief


class IngestSettings(ServiceSettings):
    replay: str | None = Field(None, description="MCAP recording to replay.")
    sim: str | None = Field(None, description="'jungle': simulate a run live instead of replaying a file.")
    sim_seed: int = Field(0, ge=0, description="Seed of the simulated world (with --sim).")
    rate: str = Field("max", description="'max' or a real-time factor (1 = real time).")
    hz: float | None = Field(None, gt=0, description="Fixed frame rate instead of the recording's stamps.")
    window: int = Field(256, ge=1, description="Frames in flight beyond the newest belief.")
    limit: int | None = Field(None, ge=1, description="Replay only the first N frames.")
    wait_for: str = Field("", description="Comma-separated services whose liveliness to await first.")

    @field_validator("rate")
    @classmethod
    def _rate(cls, value: str) -> str:
        if value != "max":
            try:
                if float(value) <= 0:
                    raise ValueError
            except ValueError:
                raise ValueError(f"rate {value!r} must be 'max' or a positive number") from None
        return value


def load_frames(settings: IngestSettings) -> list[Any]:
    """The frames to publish: from the recording (this vehicle's, or the only vehicle's) or simulated."""
    if settings.sim:
        if settings.sim != "jungle":
            raise InputError(f"ingest: --sim {settings.sim!r} is not supported; use --sim jungle")
        from hiermap.sim.config import JungleConfig
        from hiermap.sim.simulate import simulate_jungle

        cfg = JungleConfig(seed=settings.sim_seed, n_frames=settings.limit)
        return list(simulate_jungle(cfg)[0].frames)
    if not settings.replay:
        raise InputError("ingest: nothing to replay; pass --replay RECORDING.mcap (or --sim jungle)")
    from schemas.recording import read_frames, recording_info

    vehicles = recording_info(settings.replay).get("vehicles") or []
    if len(vehicles) > 1:
        chosen = settings.vehicle if settings.vehicle in vehicles else vehicles[0]
        return list(read_frames(settings.replay, vehicle=chosen))
    return list(read_frames(settings.replay))


def wire_frames(frames: list[Any], vehicle: str) -> tuple[list[Any], int]:
    """The frames as wire messages, minus those no stage could accept: not valid on the wire (NaN
    odometry, ...), another beam count than the first frame's, or a seq not above the previous one.
    Downstream the guards would reject such a frame before it reaches the joiner, and the next frame's
    chain would then point at a seq nobody holds (a stall); dropped here, the chain jumps over it and
    every stage drops it, as `run_batch(skip_rejected=True)` does. Returns (messages, number dropped)."""
    out: list[Any] = []
    n_beams: int | None = None
    for f in frames:
        try:
            msg = m.Frame.from_core(f, vehicle=vehicle)
            beams = int(msg.ranges_m.shape[0])
            if n_beams is not None and beams != n_beams:
                raise InputError(f"ranges_m has {beams} beams but the run has {n_beams}")
            if out and msg.seq <= out[-1].seq:
                raise InputError(f"seq {msg.seq} is not above the previous frame's {out[-1].seq}")
        except InputError as exc:
            log.warning("ingest: frame seq=%s dropped: %s", getattr(f, "seq", "?"), exc)
            continue
        n_beams = beams
        out.append(msg)
    return out, len(frames) - len(out)


class IngestStage(StageLogic):
    name = "ingest"

    def __init__(self, settings: IngestSettings, keys: Any):
        self.settings = settings
        self.keys = keys
        frames = load_frames(settings)
        if settings.limit:
            frames = frames[: settings.limit]
        if not frames:
            raise InputError(f"ingest: {settings.replay} holds no frames")
        self.frames, self.dropped = wire_frames(frames, settings.vehicle)
        if not self.frames:
            raise InputError(f"ingest: every frame of {settings.replay} is invalid (see the log)")
        self.seqs = [f.seq for f in self.frames]
        # encoded once at start-up: the replay's publisher thread only puts (the bytes are the same)
        self.payloads = [codec.encode(f) for f in self.frames]
        self.seq_set = set(self.seqs)
        self.acked = -1  # newest belief seq
        self.skipped_all: set[int] = set()  # frames a belief-path stage dropped (skip markers)
        self.skipped_above: set[int] = set()  # ... of those, the ones above `acked`
        self.cond = threading.Condition()
        self.sent_at: dict[int, float] = {}
        self.latency_ms: list[float] = []
        self.published = 0
        self.done = False
        # the pipeline is filled once a tenth of the frames is acknowledged: (time, frames acked) then,
        # for the steady-state rate over the rest of the replay (diag steady_ms / steady_frames)
        self.fill_count = max(1, len(self.seqs) // 10)
        self.filled: tuple[float, int] | None = None
        self.replay_ms = self.steady_ms = self.steady_frames = -1  # -1 until the replay is done
        self.rejected: dict[str, int] = {}
        self.trace: HopTrace | None = None  # the runtime's (set in setup; HIERMAP_TRACE_DIR)

    def outputs(self) -> dict[str, str]:
        return {"frame": self.keys.frame}

    # flow control: newest belief seen (on the runtime's main loop; the publisher thread waits on `cond`)
    def _on_belief(self, sample: zenoh.Sample) -> None:
        self.on_belief(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))

    def on_belief(self, key: str, payload: bytes, encoding: str, prev: int | None = None) -> None:
        """One belief (a live message, an item of a batch, or a query reply): advance the window."""
        try:
            belief = wire.decode(payload, encoding, m.Belief)
            if belief.vehicle != self.settings.vehicle:
                raise wire.Invalid(
                    f"belief.vehicle={belief.vehicle!r} but this ingest feeds {self.settings.vehicle!r}"
                )
            seq = belief.seq
        except InputError as exc:  # counted and logged; a bad ack can only delay us, never advance us
            self._reject(exc, "belief")
            return
        now = time.monotonic()
        trace = self.trace
        if trace is not None:
            trace.mark("belief", seq, now)
        with self.cond:
            t = self.sent_at.pop(seq, None)
            if t is not None:
                self.latency_ms.append((now - t) * 1e3)
            if seq > self.acked:
                self.acked = seq
                if self.skipped_above:
                    self.skipped_above = {s for s in self.skipped_above if s > seq}
                self._note_filled(now)
                self.cond.notify_all()

    def _reject(self, exc: InputError, what: str) -> None:
        reason = (
            "schema"
            if isinstance(exc, wire.WrongSchema)
            else "invalid"
            if isinstance(exc, wire.Invalid)
            else "decode"
        )
        with self.cond:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
        log.warning("%s/ingest rejected %s input (%s): %s", self.settings.vehicle, what, reason, exc)

    def _on_skip(self, sample: zenoh.Sample) -> None:
        self.on_skip(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))

    def on_skip(self, key: str, payload: bytes, encoding: str, prev: int | None = None) -> None:
        """A skip marker: a stage on the belief path dropped this frame, so release its credit."""
        service = key.rsplit("/", 1)[-1]
        if service not in BELIEF_PATH:
            return  # e.g. verify or lcai: off the frame -> belief path, the belief still comes
        try:
            marker = wire.decode(payload, encoding, m.Diagnostics)
            if marker.vehicle != self.settings.vehicle or marker.service != service:
                raise wire.Invalid(
                    f"skip marker vehicle={marker.vehicle!r} service={marker.service!r} on {key}"
                )
        except InputError as exc:
            self._reject(exc, "skip")
            return
        seq = int(marker.seq)
        with self.cond:
            if seq in self.seq_set and seq not in self.skipped_all:
                self.skipped_all.add(seq)
                if seq > self.acked:
                    self.skipped_above.add(seq)
                self._note_filled(time.monotonic())
                self.cond.notify_all()

    def _note_filled(self, now: float) -> None:
        """Remember when the pipeline filled: the first time a tenth of the frames is acked (with cond)."""
        if self.filled is None:
            n = self._done_count()
            if n >= self.fill_count:
                self.filled = (now, n)

    def _done_count(self) -> int:
        """Frames acknowledged: up to the newest belief, plus those dropped above it (call with cond)."""
        return bisect.bisect_right(self.seqs, self.acked) + len(self.skipped_above)

    def setup(self, runtime: StageRuntime) -> None:
        assert runtime.session is not None
        self.runtime = runtime
        self.trace = runtime.trace
        runtime.subscribe(self.keys.belief, self.on_belief)  # handled on the main loop (services/inbox.py)
        runtime.subscribe(self.keys.skip_all, self.on_skip)
        self.resync(runtime)
        self._thread = threading.Thread(target=self._publish_all, name="ingest-publish", daemon=True)
        self._thread.start()

    def resync(self, runtime: StageRuntime) -> None:
        """Where is the pipeline now? The newest belief and every skip marker above it (at start-up,
        and after a reconnect: beliefs and markers sent while the router was away were lost)."""
        assert runtime.session is not None
        for reply in runtime.session.get(self.keys.belief, timeout=5.0):
            if reply.ok is not None:
                self._on_belief(reply.ok)
        for sample in runtime.get_all(f"{self.keys.skip_all}?from={self.acked + 1}"):
            self._on_skip(sample)

    def _await_services(self) -> None:
        wanted = [s for s in self.settings.wait_for.split(",") if s]
        assert self.runtime.session is not None
        while wanted and not self.runtime.stop.is_set():
            alive = set()
            for reply in self.runtime.session.liveliness().get(self.keys.alive_all, timeout=2.0):
                if reply.ok is not None:
                    alive.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            wanted = [s for s in wanted if s not in alive]
            if wanted:
                self.runtime.stop.wait(0.1)

    def _publish_all(self) -> None:
        try:
            self._await_services()
            out = self.runtime.outputs["frame"]
            s = self.settings
            rate = None if s.rate == "max" else float(s.rate)
            t0, stamp0 = time.monotonic(), self.frames[0].stamp_s
            self.t_first = t0
            encoding = codec.encoding_string(m.Frame)
            # Frames that may go now are staged and sent as one batch sample (schemas/batch.py) when
            # the next frame has to wait (credit, pace) or the batch is full; paced, every frame
            # waits for its time, so each one travels alone.
            for i, frame in enumerate(self.frames):
                with self.cond:
                    if i - self._done_count() >= s.window:
                        self.cond.release()
                        try:
                            out.flush()
                        finally:
                            self.cond.acquire()
                    while i - self._done_count() >= s.window and not self.runtime.stop.is_set():
                        self.cond.wait(0.5)
                if self.runtime.stop.is_set():
                    return
                if s.hz is not None or rate is not None:
                    due = t0 + (i / s.hz if s.hz is not None else (frame.stamp_s - stamp0) / rate)
                    delay = due - time.monotonic()
                    if delay > 0:
                        out.flush()
                        if self.runtime.stop.wait(delay):
                            return
                with self.cond:
                    if frame.seq > self.acked:
                        self.sent_at[frame.seq] = time.monotonic()
                out.stage(frame.seq, self.payloads[i], encoding)
                if self.trace is not None:
                    self.trace.mark("put:frame", frame.seq)
                self.published += 1
            out.flush()
            with self.cond:
                while self._done_count() < len(self.seqs) and not self.runtime.stop.is_set():
                    self.cond.wait(0.5)
            t_end = time.monotonic()
            self.replay_ms = int((t_end - t0) * 1e3)
            if self.filled is not None:  # the rate once the pipeline is full: after its first tenth
                self.steady_ms = int((t_end - self.filled[0]) * 1e3)
                self.steady_frames = len(self.seqs) - self.filled[1]
            self.done = not self.runtime.stop.is_set()
            log.info("%s/ingest: replay done (%d frames)", s.vehicle, len(self.frames))
        except Exception:
            log.exception("ingest publisher failed")
            self.runtime.stop.set()

    def idle(self, runtime: StageRuntime) -> None:
        d = runtime.diag
        with self.cond:
            d.extra.update(
                frames=len(self.frames),
                published_frames=self.published,
                acked=self.acked,
                skipped_frames=len(self.skipped_all),
                dropped_frames=self.dropped,
                last_frame_seq=self.seqs[-1],
                done=int(self.done),
                replay_ms=self.replay_ms,
                steady_ms=self.steady_ms,
                steady_frames=self.steady_frames,
            )
            d.latency_ms.extend(self.latency_ms)
            d.rejected.update(self.rejected)
            self.latency_ms.clear()
        d.last_seq = self.acked
        d.processed = self.published
        if self.done and not getattr(self, "_done_reported", False):
            self._done_reported = True
            runtime.publish_diag()
