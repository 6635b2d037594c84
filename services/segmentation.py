"""Segmentation service: Frame → Label (thesis §3.3), one process per vehicle.

Inputs `<p>/<v>/frame`; output `<p>/<v>/label`. A frame the segmenter rejects (`FrameRejected`)
gets no label; downstream sees the label chain jump over that seq and drops it too, exactly as
`run_batch(..., skip_rejected=True)` does offline. The runtime publishes a skip marker for it on
`<p>/<v>/skip/segmentation` (services/stage.py), so the ingest counts the frame as done and any
number of consecutive rejections fits through its credit window.
"""

from __future__ import annotations

from typing import Any

from schemas import messages as m
from schemas.base import trusted
from services.common import VehicleGuard, load_pipeline_config
from services.settings import ServiceSettings
from services.stage import Input, StageLogic


class SegmentationStage(StageLogic):
    name = "segmentation"

    def __init__(self, settings: ServiceSettings, keys: Any):
        from hiermap.segmentation import Segmenter

        self.keys = keys
        self.vehicle = settings.vehicle
        self.segmenter = Segmenter(load_pipeline_config(settings.pipeline_config).segmentation)
        self.guard = VehicleGuard(settings.vehicle)

    def inputs(self) -> dict[str, Input]:
        return {"frame": Input(self.keys.frame, m.Frame)}

    def outputs(self) -> dict[str, str]:
        return {"label": self.keys.label}

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        label = self.segmenter.step(parts["frame"].to_core())
        with trusted():  # our own output from the core: every consumer validates it when decoding
            return [("label", m.Label.from_core(label, vehicle=self.vehicle))]
