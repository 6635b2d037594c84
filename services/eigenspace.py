"""Eigenspace service: Frame + Label → EigenFrame (+ EigenModel on rebuild) (thesis §3.4, §3.6.7).

Inputs `<p>/<v>/frame` and `<p>/<v>/label`, joined on seq; outputs `<p>/<v>/eigen/model` (published
first, at the seq of the rebuild) and `<p>/<v>/eigen/frame`. The model output doubles as the
late-joiner cache: `get("<p>/<v>/eigen/model")` returns the current model at once.
"""

from __future__ import annotations

from typing import Any

from schemas import messages as m
from schemas.base import trusted
from services.common import VehicleGuard, load_pipeline_config
from services.settings import ServiceSettings
from services.stage import Input, StageLogic


class EigenspaceStage(StageLogic):
    name = "eigenspace"

    def __init__(self, settings: ServiceSettings, keys: Any):
        from hiermap.eigenspace import Eigenspace

        cfg = load_pipeline_config(settings.pipeline_config)
        self.keys = keys
        self.vehicle = settings.vehicle
        self.eigenspace = Eigenspace(cfg.eigenspace, cfg.alignment)
        self.guard = VehicleGuard(settings.vehicle)

    def inputs(self) -> dict[str, Input]:
        return {"frame": Input(self.keys.frame, m.Frame), "label": Input(self.keys.label, m.Label)}

    def outputs(self) -> dict[str, str]:
        return {"model": self.keys.eigen_model, "eigenframe": self.keys.eigen_frame}

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        ef, model = self.eigenspace.step(parts["frame"].to_core(), parts["label"].to_core())
        out: list[tuple[str, Any]] = []
        with trusted():  # our own outputs from the core: every consumer validates them when decoding
            if model is not None:
                out.append(("model", m.EigenModel.from_core(model, vehicle=self.vehicle)))
            out.append(("eigenframe", m.EigenFrame.from_core(ef, vehicle=self.vehicle)))
        return out
