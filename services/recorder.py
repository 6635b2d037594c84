"""Recorder service: journals every data key of a vehicle (and the UAV images) to MCAP and answers
history range queries.

Subscribes `<p>/<v>/**` and `<p>/uav/*/image` (not diag, queries or liveliness). Each message is
validated (schema from its key, codec checks), de-duplicated by (key, seq, bytes) — restarted
stages republish from seq 0 — and appended to the MCAP file through `schemas.recording.
RecordingWriter`: the same channels, schemas and codec bytes as the offline runner's output. A
message's log time is the stamp of the frame with its seq (it waits in memory until that frame is
known). The file is finished (summary, index) on SIGINT/SIGTERM.

Queryable `<p>/<v>/query/history?key=<key or suffix>&from=<seq>&to=<seq>&last=<n>` replies with the
journaled messages in seq order. After a crash the recorder starts over: it re-fetches every key's
history from the producers' own journals (see services/stage.py) and rewrites the file.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from pathlib import Path
from typing import Any

import zenoh
from pydantic import Field

from hiermap.errors import InputError
from schemas.keys import message_class_for_key
from schemas.messages import Frame, GeoImage
from services.common import VehicleGuard
from services.journal import parse_range, query_params
from services.settings import ServiceSettings
from services.stage import StageLogic, StageRuntime
from services.wire import WrongSchema, decode

log = logging.getLogger(__name__)
SKIP_SUFFIXES = ("diag", "query/node", "query/map", "query/history")


class RecorderSettings(ServiceSettings):
    output: str | None = Field(None, description="MCAP file to write (none: keep in memory, serve queries).")


class RecorderStage(StageLogic):
    name = "recorder"

    def __init__(self, settings: RecorderSettings, keys: Any):
        self.settings = settings
        self.keys = keys
        self.prefix = settings.prefix
        self.lock = threading.Lock()
        self.store: dict[str, dict[int, list[tuple[bytes, str, Any, bytes]]]] = {}
        self.trimmed: dict[str, int] = {}  # per key: seqs below this were dropped from memory
        self.stamps: dict[int, float] = {}
        self.unstamped: dict[int, list[tuple[str, Any]]] = {}  # seq -> messages waiting for their frame
        self.writer: Any = None
        self.counts: dict[str, int] = {}
        self.guard = VehicleGuard(settings.vehicle)

    # ---- intake (callback threads: lean, one lock) ----------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.ingest(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))

    def ingest(self, key: str, payload: bytes, encoding: str) -> None:
        rt = self.runtime
        suffix = key[len(self.keys.base) + 1 :] if key.startswith(self.keys.base + "/") else key
        if suffix in SKIP_SUFFIXES or suffix.startswith("alive/"):
            return
        digest = hashlib.blake2b(payload, digest_size=16).digest()
        try:
            cls = message_class_for_key(key, self.prefix)
            msg = decode(payload, encoding, cls)
        except (WrongSchema, InputError) as exc:
            with self.lock:
                rt.diag.reject("schema" if isinstance(exc, WrongSchema) else "decode", str(exc), key)
            return
        with self.lock:
            rt.diag.received += 1
            if not key.startswith(f"{self.prefix}/uav/"):
                try:
                    self.guard.check(key, msg)
                except InputError as exc:
                    rt.diag.reject("invalid", str(exc), key)
                    return
            seq = int(msg.seq)
            by_seq = self.store.setdefault(key, {})
            if seq < self.trimmed.get(key, 0) or any(d == digest for _p, _e, _m, d in by_seq.get(seq, ())):
                rt.diag.extra["duplicates"] = rt.diag.extra.get("duplicates", 0) + 1
                return
            by_seq.setdefault(seq, []).append((payload, encoding, msg, digest))
            if len(by_seq) > self.settings.history_max:  # memory bound; the MCAP file keeps everything
                oldest = min(by_seq)
                del by_seq[oldest]
                self.trimmed[key] = oldest + 1
            self.counts[suffix] = self.counts.get(suffix, 0) + 1
            rt.diag.processed += 1
            if isinstance(msg, Frame):
                self.stamps[int(msg.seq)] = float(msg.stamp_s)
                rt.diag.last_seq = max(rt.diag.last_seq, int(msg.seq))
            self._journal(key, msg)

    def _write(self, key: str, msg: Any, stamp: float) -> None:
        if isinstance(msg, Frame):
            self.writer.write_frame(msg.to_core(), vehicle=msg.vehicle)
        else:
            self.writer.write_message(key, msg, stamp)

    def _journal(self, key: str, msg: Any) -> None:
        """Append to the MCAP now when the log time (the frame's stamp) is known, else when it is."""
        if self.writer is None:
            return
        if isinstance(msg, (Frame, GeoImage)):
            self._write(key, msg, float(msg.stamp_s))
            if isinstance(msg, Frame):
                for k, waiting in self.unstamped.pop(int(msg.seq), []):
                    self._write(k, waiting, float(msg.stamp_s))
            return
        stamp = self.stamps.get(int(msg.seq))
        if stamp is None:
            self.unstamped.setdefault(int(msg.seq), []).append((key, msg))
        else:
            self._write(key, msg, stamp)

    def _flush(self) -> None:
        """At shutdown: messages whose frame never came are written with log time 0."""
        for seq in sorted(self.unstamped):
            for key, msg in self.unstamped[seq]:
                self._write(key, msg, 0.0)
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
        self._subs = [
            s.declare_subscriber(f"{self.keys.base}/**", self._on_sample),
            s.declare_subscriber(self.keys.all_uav_images, self._on_sample),
        ]
        self._q = s.declare_queryable(self.keys.query_history, self._on_history, complete=True)
        self.resync(runtime)

    def resync(self, runtime: StageRuntime) -> None:
        """Catch up: every producer journal, from the start (duplicates of live samples are dropped).
        At start-up, and again after a router restart or when a service (re)appears (services/stage.py):
        what was published while the router was away reached no subscriber."""
        for sel in (f"{self.keys.base}/**?from=0", f"{self.keys.all_uav_images}?from=0"):
            for sample in runtime.get_all(sel):  # bounded; a timed-out query runs the resync again
                self.ingest(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))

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
            items = [(p, e) for s in seqs for p, e, _m, _d in by_seq[s]]
        for payload, encoding in items:
            query.reply(self.keys.query_history, payload, encoding=encoding, attachment=key.encode())
