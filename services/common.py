"""Helpers shared by the stage services: the pipeline config file and the per-vehicle input checks.

`load_pipeline_config` is how every stage process gets the same `PipelineConfig` as the offline
runner (`--pipeline-config FILE`, YAML or JSON; no file = the defaults). `VehicleGuard` is the
stage-side part of input validation that the codec cannot do alone: the message's `vehicle` must be
the one this process serves, and a frame stream keeps one beam count (the first accepted frame's).
`HopTrace` records per-seq timestamps for the latency breakdown of `services.bench.hops` (off
unless `HIERMAP_TRACE_DIR` is set).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from hiermap.errors import ConfigError
from services.wire import Invalid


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
    seq: `recv:<stream>` (the main loop took the part from its inbox), `p0` / `p1` (around `process()`),
    `put:<stream>` (after the output's put), and in the ingest `put:frame` and `belief` (received).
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


def _signature(msg: Any) -> tuple[int, ...] | None:
    """The sizes that stay fixed along one stream: beams of a frame, λ of an eigenframe, (d, λ) of a
    model. None for messages without such sizes."""
    name = type(msg).__name__
    if name == "Frame":
        return (int(msg.ranges_m.shape[0]),)
    if name == "EigenFrame":
        return (int(msg.w.shape[0]),)
    if name == "EigenModel":
        return (int(msg.mean.shape[0]), int(msg.basis.shape[1]))
    return None


class VehicleGuard:
    """Rejects messages of another vehicle and messages whose fixed sizes (beams, λ, d) differ from
    the first accepted message of the same stream. The codec already checked each message on its
    own (dtypes, shapes consistent within it, finite numbers, caps); this is the across-messages
    part, so a forged frame with another beam count can never take the place of a real one."""

    def __init__(self, vehicle: str):
        self.vehicle = vehicle
        self.sizes: dict[str, tuple[int, ...]] = {}

    def check(self, stream: str, msg: Any) -> None:
        if getattr(msg, "vehicle", self.vehicle) != self.vehicle:
            raise Invalid(f"{stream}.vehicle={msg.vehicle!r} but this service serves {self.vehicle!r}")
        sig = _signature(msg)
        if sig is None:
            return
        ref = self.sizes.setdefault(stream, sig)
        if sig != ref:
            raise Invalid(f"{stream} seq={msg.seq}: sizes {sig} but the stream has {ref}")
