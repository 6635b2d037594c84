"""Eigenspace service: Frame → EigenFrame (+ EigenModel), then Frame + Label absorbed (thesis §3.4,
§3.6.7).

Inputs `<p>/<v>/frame` and `<p>/<v>/label`, joined on seq; outputs `<p>/<v>/eigen/model` and
`<p>/<v>/eigen/frame`. A frame is projected (`Eigenspace.project`) and published as soon as it is
next in line, while segmentation labels it on the other core; its label, when it comes, is absorbed
(`absorb`), and a rebuild it triggers is published with the next frame's eigenframe, at that seq
(published first). A frame the segmenter will refuse (same checks) is not projected ahead. The model
output doubles as the late-joiner cache: `get("<p>/<v>/eigen/model")` returns the current model.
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
        self.max_step_m = cfg.segmentation.max_step_m
        self._frame: Any = None  # the core Frame projected ahead, until its label is absorbed

    def inputs(self) -> dict[str, Input]:
        return {"frame": Input(self.keys.frame, m.Frame), "label": Input(self.keys.label, m.Label)}

    def outputs(self) -> dict[str, str]:
        return {"model": self.keys.eigen_model, "eigenframe": self.keys.eigen_frame}

    def early_parts(self) -> tuple[str, ...]:
        return ("frame",)

    def early(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        from hiermap.segmentation import FrameRejected, check_motion

        frame = parts["frame"].to_core()
        try:  # a frame segmentation refuses gets no label (its seq is skipped): nothing ahead for it
            check_motion(frame, self.eigenspace.n_frames == 0, self.max_step_m)
            return self._project(frame)
        except FrameRejected:
            return []  # counted where the seq is consumed (segmentation; here `process` if labelled)

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        if self._frame is None or self._frame.seq != seq:  # not projected ahead: project now, as offline
            out = self._project(parts["frame"].to_core())
        frame, self._frame = self._frame, None
        self.eigenspace.absorb(frame, parts["label"].to_core())
        return out

    def _project(self, frame: Any) -> list[tuple[str, Any]]:
        ef, model = self.eigenspace.project(frame)
        self._frame = frame
        out: list[tuple[str, Any]] = []
        with trusted():  # our own outputs from the core: every consumer validates them when decoding
            if model is not None:
                out.append(("model", m.EigenModel.from_core(model, vehicle=self.vehicle)))
            out.append(("eigenframe", m.EigenFrame.from_core(ef, vehicle=self.vehicle)))
        return out
