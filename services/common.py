"""Helpers shared by the stage services: the pipeline config file and the per-vehicle input checks.

`load_pipeline_config` is how every stage process gets the same `PipelineConfig` as the offline
runner (`--pipeline-config FILE`, YAML or JSON; no file = the defaults). `VehicleGuard` is the
stage-side part of input validation that the codec cannot do alone: the message's `vehicle` must be
the one this process serves, and a frame stream keeps one beam count (the first accepted frame's).
"""

from __future__ import annotations

import json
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


class VehicleGuard:
    """Rejects messages of another vehicle and frames whose beam count differs from the stream's."""

    def __init__(self, vehicle: str):
        self.vehicle = vehicle
        self.n_beams: int | None = None

    def check(self, stream: str, msg: Any) -> None:
        if getattr(msg, "vehicle", self.vehicle) != self.vehicle:
            raise Invalid(f"{stream}.vehicle={msg.vehicle!r} but this service serves {self.vehicle!r}")
        if stream == "frame":
            n = int(msg.ranges_m.shape[0])
            if self.n_beams is None:
                self.n_beams = n
            elif n != self.n_beams:
                raise Invalid(f"frame seq={msg.seq}: {n} beams but the stream has {self.n_beams}")
