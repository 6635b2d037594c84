"""Recorder service: journals every data key of a vehicle (and the UAV images) to MCAP and answers
history range queries.

Subscribes `<p>/<v>/**` and `<p>/uav/*/image` (not diag, queries or liveliness). Each payload is
journaled as the producer published it (its bytes, not a re-encoding), de-duplicated by (key, seq,
bytes) — restarted stages republish from seq 0 — and, with `-o FILE`, appended to the MCAP file
through `schemas.recording.RecordingWriter.write_encoded`: the same channels, schemas, codec bytes
and log times as the offline runner's output. A message's log time is the stamp of the frame with
its seq (it waits in memory until that frame is known). The file is finished (summary, index) on
SIGINT/SIGTERM.

How much is validated: what the journal's readers need, nothing they do themselves.
* Always: the key names a known message (`schemas.keys`), the encoding's schema id is that class's
  (`schema`), the codec framing and the header's `seq` and `vehicle` (`decode`, `schemas.
  recording_peek`), and the vehicle is this one (`invalid`; UAV images excepted). A payload that
  fails is counted in diag `rejected` and journaled nowhere.
* With a file: the full `codec.decode` (every value: NaN, ranges, caps) and the fixed sizes of a
  stream (`VehicleGuard`: beams, λ, (d, λ)), because one recorded message that does not decode makes
  `read_messages`/`read_frames` refuse the whole file; the Foxglove scan/odometry channels need the
  decoded frame anyway. For the same reason (`read_frames` refuses two frames at one seq) a second,
  different frame at a seq already written is rejected (`invalid`). The recorder has no joiner (it
  journals in arrival order), so the stages' rule "the sizes of the first message consumed in seq
  order" reads here as its file's readers read it, in seq order: the reference is the lowest seq
  journaled on the key (`VehicleGuard.admit_unordered`); a message below it becomes the reference.
  A forged far-future message that arrives first is journaled next to the real stream (as the
  file-less recorder keeps one) but no longer locks it out; a restarted recorder re-fetches from
  seq 0 and starts over from the real stream's first message.
* Without a file (only history queries, e.g. `hiermap bench pipeline`): no value checks; the
  consumers of a history reply decode and validate it like any live sample, so a payload with a
  well-formed header but bad arrays would be served and refused there; it is kept next to, never
  instead of, the real message of its seq.

Queryable `<p>/<v>/query/history?key=<key or suffix>&from=<seq>&to=<seq>&last=<n>` replies with the
journaled messages in seq order. After a crash the recorder starts over: it re-fetches every key's
history from the producers' own journals (see services/stage.py) and rewrites the file.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

import zenoh
from pydantic import Field

from hiermap.errors import InputError
from schemas import codec
from schemas.keys import message_class_for_key
from schemas.messages import Frame, GeoImage
from schemas.recording_peek import peek
from services.common import VehicleGuard
from services.journal import Watermarks, parse_range, prev_of, query_params
from services.settings import ServiceSettings
from services.stage import StageLogic, StageRuntime
from services.wire import Invalid, WrongSchema

log = logging.getLogger(__name__)
SKIP_SUFFIXES = ("diag", "query/node", "query/map", "query/history")


class RecorderSettings(ServiceSettings):
    output: str | None = Field(None, description="MCAP file to write (none: keep in memory, serve queries).")


class RecorderStage(StageLogic):
    name = "recorder"
    batch_s = 0.1  # off the frame -> belief path: one wake-up per batch (services/stage.py)

    def __init__(self, settings: RecorderSettings, keys: Any):
        self.settings = settings
        self.keys = keys
        self.prefix = settings.prefix
        self.lock = threading.Lock()
        self.store: dict[str, dict[int, list[tuple[bytes, str]]]] = {}  # key -> seq -> (payload, encoding)
        self.trimmed: dict[str, int] = {}  # per key: seqs below this were dropped from memory
        self.stamps: dict[int, float] = {}
        self.unstamped: dict[int, list[tuple[str, type, bytes, int]]] = {}  # seq -> waiting for its frame
        self.writer: Any = None
        self.counts: dict[str, int] = {}
        self.guard = VehicleGuard(settings.vehicle)
        self._classes: dict[str, tuple[str, type | None]] = {}  # key -> (suffix, class; None = not journaled)
        self._uav_base = f"{self.prefix}/uav/"
        self.marks = Watermarks()  # per key, held with an unbroken chain up to; resyncs fetch from there

    # ---- intake (the runtime's main loop; the lock is for the history queryable's threads) ----
    def _on_sample(self, sample: zenoh.Sample) -> int | None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        return self.ingest(key, payload, str(sample.encoding), prev_of(sample))

    def _class_of(self, key: str) -> tuple[str, type | None]:
        """(suffix, message class) of a key; class None for the keys not journaled (diag, queries,
        liveliness). Raises MessageError for a key that carries no known message."""
        known = self._classes.get(key)
        if known is None:
            suffix = key[len(self.keys.base) + 1 :] if key.startswith(self.keys.base + "/") else key
            skip = suffix in SKIP_SUFFIXES or suffix.startswith("alive/")
            known = (suffix, None if skip else message_class_for_key(key, self.prefix))
            if len(self._classes) < 100_000:  # keys are few (streams, clouds, skips); bound it anyway
                self._classes[key] = known
        return known

    def ingest(self, key: str, payload: bytes, encoding: str, prev: int | None = None) -> int | None:
        """Validate one received payload and journal it as it is (see the module docstring for how much
        is validated: the full codec decode when a file is written, the framing otherwise). `prev` is
        the sample's chain link (the previous seq its producer published on the key). Returns the
        payload's seq (journaled now or before), None when it was not for the journal or rejected."""
        rt = self.runtime
        try:
            suffix, cls = self._class_of(key)
            if cls is None:
                return None
            schema = encoding.rsplit(";", 1)[-1].strip() if ";" in encoding else ""
            if schema and schema != cls.SCHEMA_ID:
                raise WrongSchema(f"encoding schema {schema[:60]!r} is not the expected {cls.SCHEMA_ID!r}")
            if self.writer is not None:  # the file's readers refuse it whole for one undecodable message
                msg: Any = codec.decode(payload, cls)
                seq, vehicle = int(msg.seq), msg.vehicle
            else:  # history replies: their consumers decode (validate) them
                msg = None
                fields = peek(payload, cls)
                seq, vehicle = fields["seq"], fields["vehicle"]
        except InputError as exc:  # WrongSchema, DecodeError, MessageError (unknown key)
            with self.lock:
                rt.diag.received += 1
                rt.diag.reject("schema" if isinstance(exc, WrongSchema) else "decode", str(exc), key)
            return None
        with self.lock:
            rt.diag.received += 1
            if not key.startswith(self._uav_base):
                try:
                    if vehicle != self.guard.vehicle:
                        raise Invalid(f"{key}.vehicle={vehicle!r} but we serve {self.guard.vehicle!r}")
                    if msg is not None:  # sizes against the lowest seq journaled (module docstring)
                        self.guard.admit_unordered(key, msg)
                except InputError as exc:
                    rt.diag.reject("invalid", str(exc), key)
                    return None
            by_seq = self.store.get(key)
            if by_seq is None:
                by_seq = self.store[key] = {}
            same_seq = by_seq.get(seq)
            if seq < self.trimmed.get(key, 0) or (
                same_seq is not None and any(p == payload for p, _e in same_seq)
            ):
                rt.diag.extra["duplicates"] = rt.diag.extra.get("duplicates", 0) + 1
                return seq
            if same_seq is not None and cls is Frame and msg is not None:  # read_frames refuses the file
                rt.diag.reject("invalid", f"{key}: a second, different frame at seq {seq}", key)
                return None
            if same_seq is None:
                by_seq[seq] = [(payload, encoding)]
                if len(by_seq) > self.settings.history_max:  # memory bound; the MCAP file keeps everything
                    oldest = min(by_seq)
                    del by_seq[oldest]
                    self.trimmed[key] = oldest + 1
            else:
                same_seq.append((payload, encoding))
            self.counts[suffix] = self.counts.get(suffix, 0) + 1
            rt.diag.processed += 1
            if cls is Frame:
                rt.diag.last_seq = max(rt.diag.last_seq, seq)
            if prev is not None:
                self.marks.add(key, seq, prev)
            if msg is not None:
                self._journal(key, cls, payload, msg)
        return seq

    def _write(self, key: str, cls: type, payload: bytes, seq: int, stamp: float, msg: Any = None) -> None:
        if cls is Frame:
            self.writer.write_frame_message(msg, payload)
        else:
            self.writer.write_encoded(key, cls, payload, stamp, seq)

    def _journal(self, key: str, cls: type, payload: bytes, msg: Any) -> None:
        """Append to the MCAP now when the log time (the frame's stamp) is known, else when it is."""
        seq = int(msg.seq)
        if cls is Frame or cls is GeoImage:
            stamp = float(msg.stamp_s)
            self._write(key, cls, payload, seq, stamp, msg)
            if cls is Frame:
                self.stamps[seq] = stamp
                for k, c, p, s in self.unstamped.pop(seq, []):
                    self._write(k, c, p, s, stamp)
            return
        stamp = self.stamps.get(seq)
        if stamp is None:
            self.unstamped.setdefault(seq, []).append((key, cls, payload, seq))
        else:
            self._write(key, cls, payload, seq, stamp)

    def _flush(self) -> None:
        """At shutdown: messages whose frame never came are written with log time 0."""
        for seq in sorted(self.unstamped):
            for key, cls, payload, s in self.unstamped[seq]:
                self._write(key, cls, payload, s, 0.0)
        self.unstamped.clear()

    # ---- lifecycle --------------------------------------------------------------------------------
    def setup(self, runtime: StageRuntime) -> None:
        from schemas.recording import RecordingWriter

        assert runtime.session is not None
        self.runtime = runtime
        if self.settings.output:
            Path(self.settings.output).parent.mkdir(parents=True, exist_ok=True)
            self.writer = RecordingWriter(
                self.settings.output,
                vehicle=self.settings.vehicle,
                prefix=self.prefix,
                metadata={"source": "hiermap recorder"},
            )
        s = runtime.session
        # on the main loop, one call per message (a batch's items one by one; services/inbox.py)
        runtime.subscribe(f"{self.keys.base}/**", self.ingest)
        runtime.subscribe(self.keys.all_uav_images, self.ingest)
        self._q = s.declare_queryable(self.keys.query_history, self._on_history, complete=True)
        self.resync(runtime)

    def resync(self, runtime: StageRuntime) -> None:
        """Catch up on what reached no subscriber (at start-up; after a router restart or when a service
        (re)appears, services/stage.py). With nothing journaled yet: every producer journal from seq 0.
        Then: the newest sample of every key (`?last=1`, which also finds new keys), and each key
        whose newest seq is beyond its watermark from the seq after it, so a resync costs one query per
        key with a gap instead of the whole journal again. Duplicates of what is held are dropped."""
        base = self.keys.base
        with self.lock:
            known = bool(self.marks)
        selectors = []
        if not known:
            selectors.append(f"{base}/**?from=0")
        else:
            newest: dict[str, int] = {}
            for sample in runtime.get_all(f"{base}/**?last=1"):  # bounded; a timeout re-runs the resync
                seq = self._on_sample(sample)
                if seq is not None:
                    newest[str(sample.key_expr)] = max(seq, newest.get(str(sample.key_expr), -1))
            with self.lock:
                marks = {key: self.marks.get(key) for key in newest}
            selectors += [f"{key}?from={marks[key] + 1}" for key, seq in newest.items() if seq > marks[key]]
        selectors.append(f"{self.keys.all_uav_images}?from=0")  # few, all at seq 0
        for sel in selectors:
            for sample in runtime.get_all(sel):
                self._on_sample(sample)

    def idle(self, runtime: StageRuntime) -> None:
        with self.lock:
            runtime.diag.extra.update({f"n_{k.replace('/', '_')}": v for k, v in self.counts.items()})

    def close(self) -> None:
        with self.lock:
            if self.writer is not None:
                self._flush()
                self.writer.close()
                log.info("recorder wrote %s", self.settings.output)
                self.writer = None

    def _resolve(self, key: str) -> str:
        if key.startswith(self.prefix + "/"):
            return key
        return f"{self.keys.base}/{key}"

    def _on_history(self, query: zenoh.Query) -> None:
        params = query_params(query)
        raw = params.get("key")
        if not raw:
            query.reply_err(
                "query/history needs ?key=<key or suffix, e.g. belief>;from=<seq>;to=<seq>;last=<n>"
            )
            return
        try:
            first, last_seq, newest = parse_range(params)
        except InputError as exc:
            query.reply_err(str(exc))
            return
        key = self._resolve(raw)
        with self.lock:
            by_seq = self.store.get(key, {})
            seqs = sorted(
                s for s in by_seq if (first is None or s >= first) and (last_seq is None or s <= last_seq)
            )
            if newest is not None:
                seqs = seqs[-newest:] if newest > 0 else []
            items = [item for s in seqs for item in by_seq[s]]
        for payload, encoding in items:
            query.reply(self.keys.query_history, payload, encoding=encoding, attachment=key.encode())
