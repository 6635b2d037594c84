"""Helpers shared by the stage services: the pipeline config file, the recording a command replays,
and the per-vehicle input checks.

`load_pipeline_config` is how every stage process gets the same `PipelineConfig` as the offline
runner (`--pipeline-config FILE`, YAML or JSON; no file = the defaults). `VehicleGuard` is the
stage-side part of input validation that the codec cannot do alone: the message's `vehicle` must be
the one this process serves, and a stream keeps the sizes (beams, λ, d) of the first message the
process consumes in seq order, not of whichever arrives first.
`HopTrace` records per-seq timestamps for the latency breakdown of `services.bench.hops` (off
unless `HIERMAP_TRACE_DIR` is set).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from hiermap.errors import ConfigError, InputError
from services.wire import Invalid


def replay_info(path: str, option: str) -> dict[str, Any]:
    """`recording_info` of a recording a command is about to replay (before it starts any process):
    an InputError naming `option` when the file is missing or holds no frames; a file that is not a
    readable recording raises the reader's RecordingError (it says how to fix it)."""
    from schemas.recording import recording_info

    if not Path(path).is_file():
        raise InputError(f"{option} {path!r} does not exist (bundled ones: recordings/*.mcap)")
    info = recording_info(path)
    if not info.get("frames"):
        raise InputError(f"{option} {path!r} holds no frames (`hiermap info {path}` lists its channels)")
    return info


def load_pipeline_config(path: str | None) -> Any:
    from hiermap.pipeline import PipelineConfig

    if not path:
        return PipelineConfig()
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"pipeline config {path!r} does not exist (pass --pipeline-config FILE.yaml)")
    text = p.read_text()
    try:
        if p.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
        return PipelineConfig.model_validate(data)
    except Exception as exc:
        raise ConfigError(f"pipeline config {path!r} is invalid: {exc}") from None


class HopTrace:
    """Monotonic timestamps (one clock for every process of the machine) of one service's events per
    seq: `recv:<stream>` (the main loop took the part from its inbox), `p0` / `p1` (around
    `process()`), `e0` / `e1` (around `early()`), `put:<stream>` (after the output's put), and in the
    ingest `put:frame` and `belief` (received).
    Kept in memory and written as JSON to `$HIERMAP_TRACE_DIR/<vehicle>-<service>-<pid>.json` when
    the service stops; `from_env` returns None when the variable is unset (the default: no cost)."""

    def __init__(self, path: Path):
        self.path = path
        self.events: list[tuple[str, int, float]] = []

    @classmethod
    def from_env(cls, vehicle: str, service: str) -> HopTrace | None:
        where = os.environ.get("HIERMAP_TRACE_DIR")
        return cls(Path(where) / f"{vehicle}-{service}-{os.getpid()}.json") if where else None

    def mark(self, event: str, seq: int, t: float | None = None) -> None:
        self.events.append((event, seq, time.monotonic() if t is None else t))

    def dump(self) -> None:
        self.path.write_text(json.dumps(self.events))


def _signature(msg: Any) -> tuple[str, tuple[int, ...]] | None:
    """(what, sizes) of the sizes that stay fixed along one stream: beams of a frame, λ of an
    eigenframe, (d, λ) of a model. None for messages without such sizes."""
    name = type(msg).__name__
    if name == "Frame":
        return "ranges_m gives beams", (int(msg.ranges_m.shape[0]),)
    if name == "EigenFrame":
        return "w gives λ", (int(msg.w.shape[0]),)
    if name == "EigenModel":
        return "mean/basis give (d, λ)", (int(msg.mean.shape[0]), int(msg.basis.shape[1]))
    return None


def _show(sizes: tuple[int, ...]) -> str:
    return str(sizes[0]) if len(sizes) == 1 else str(sizes)


class VehicleGuard:
    """The across-messages input checks of one service (the codec already checked each message on
    its own: dtypes, shapes consistent within it, finite numbers, caps): the message's vehicle must
    be the one served, and the sizes that stay fixed along a stream (beams of a frame, λ of an
    eigenframe, (d, λ) of a model) must be the stream's *reference* sizes.

    The reference is the sizes of the first message of the stream the service CONSUMES in seq
    order (`admit`, called by `StageRuntime` for each part of a seq the joiner releases, just before
    `process`), never of the first one that arrives: without authentication a forger may publish
    first — a far-future seq, or a copy of a seq already done — and such a message is never consumed
    (or only when its seq comes), so it cannot lock the real stream out. What is checked when:
    * `check`, at receive time (before the joiner): the vehicle, and the sizes against the
      reference once there is one — an early reject, so a wrong-size copy never takes the place of
      the real message of its seq in the joiner (which keeps the first copy). It never sets the
      reference.
    * `admit`, at consume time: the first message consumed on a stream sets the reference, any
      later one must match it; a mismatch raises `Invalid` naming the stream, seq, field and both
      sizes, and the runtime skips the seq like any rejected one (diag `invalid`, skip marker).
      Side inputs (not joined) are consumed as they arrive, so there arrival order is consume order.
    * `admit_unordered`, for a consumer that keeps every message in arrival order without a joiner
      (the recorder): the reference is the lowest seq admitted so far, the first one its file's
      readers meet (they read in seq order); a message below it becomes the reference.
    A restarted service starts with no reference and replays its inputs from seq 0, so the reference
    is re-established from the stream's first message in seq order."""

    def __init__(self, vehicle: str):
        self.vehicle = vehicle
        self.sizes: dict[str, tuple[int, ...]] = {}  # per stream: the reference sizes ...
        self.ref_seq: dict[str, int] = {}  # ... and the seq of the message they come from

    def check(self, stream: str, msg: Any) -> None:
        """Receive time: the vehicle, and the sizes once the stream has a reference."""
        if getattr(msg, "vehicle", self.vehicle) != self.vehicle:
            raise Invalid(f"{stream}.vehicle={msg.vehicle!r} but this service serves {self.vehicle!r}")
        self.compare(stream, msg)

    def compare(self, stream: str, msg: Any) -> bool:
        """Consume time, before `admit`: the sizes against the reference (raises `Invalid`); False
        when `stream` has no reference yet (the caller then admits the message: one signature per
        message in the common case, where the reference is set)."""
        sig = _signature(msg)
        if sig is not None and stream not in self.sizes:
            return False
        self._compare(stream, msg, sig)
        return True

    def admit(self, stream: str, msg: Any) -> None:
        """Consume time (seq order): the first message consumed on `stream` sets its reference."""
        if not self.compare(stream, msg):
            self.sizes[stream], self.ref_seq[stream] = _signature(msg)[1], int(msg.seq)  # type: ignore[index]

    def admit_unordered(self, stream: str, msg: Any) -> None:
        """For a consumer without a joiner: the lowest seq admitted so far is the reference."""
        sig = _signature(msg)
        if sig is not None and int(msg.seq) < self.ref_seq.get(stream, 1 << 62):
            self.sizes[stream], self.ref_seq[stream] = sig[1], int(msg.seq)
            return
        self._compare(stream, msg, sig)

    def _compare(self, stream: str, msg: Any, sig: tuple[str, tuple[int, ...]] | None) -> None:
        ref = None if sig is None else self.sizes.get(stream)
        if sig is not None and ref is not None and sig[1] != ref:
            what, sizes = sig
            raise Invalid(
                f"{stream} seq={msg.seq}: {what} {_show(sizes)}, but the stream's reference (seq "
                f"{self.ref_seq[stream]}, its first message in seq order) has {_show(ref)}"
            )
