"""The method as one object: segmentation (§3.3) → eigenspace (§3.4) → topological Bayes filter (§3.5)
→ geometric verification of the filter's claim (`hiermap.verify`, not in the thesis).

`HierMapper.step` is only the composition of the stages, each seeing exactly what the
distributed service sends it (Frame; Frame + Label; Label + EigenFrame + EigenModel; Frame + Label +
Belief), so a run through separate processes gives identical outputs. `verify.enabled=False` skips
the verification (`StepOutput.verification` is None): the thesis-pure method. A rejected frame
(`FrameRejected`) is refused by the segmenter before any stage changes state;
`run_batch(..., skip_rejected=True)` logs and drops such frames instead of raising.
`PipelineConfig.model_dump_json()` is what gets saved with results.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

from pydantic import BaseModel, ConfigDict, Field

from hiermap.alignment import AlignmentConfig
from hiermap.bayes import BayesConfig, TopologicalFilter
from hiermap.eigenspace import Eigenspace, EigenspaceConfig
from hiermap.segmentation import FrameRejected, SegmentationConfig, Segmenter
from hiermap.types import Frame, StepOutput
from hiermap.verify import Verifier, VerifyConfig

log = logging.getLogger(__name__)


class PipelineConfig(BaseModel):
    """All method parameters; defaults run with no file."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    segmentation: SegmentationConfig = Field(default_factory=SegmentationConfig)
    eigenspace: EigenspaceConfig = Field(default_factory=EigenspaceConfig)
    bayes: BayesConfig = Field(default_factory=BayesConfig)
    alignment: AlignmentConfig = Field(default_factory=AlignmentConfig)
    verify: VerifyConfig = Field(default_factory=VerifyConfig)


class HierMapper:
    """Runs the stages in-process (one `step` per frame)."""

    def __init__(self, cfg: PipelineConfig = PipelineConfig()) -> None:
        self.cfg = cfg
        self.segmenter = Segmenter(cfg.segmentation)
        self.eigenspace = Eigenspace(cfg.eigenspace, cfg.alignment)
        self.filter = TopologicalFilter(cfg.bayes)
        self.verifier = Verifier(cfg.verify) if cfg.verify.enabled else None

    def step(self, frame: Frame) -> StepOutput:
        """Label, project and localise one frame; raises FrameRejected (no state changed) on bad input."""
        label = self.segmenter.step(frame)
        eig, model = self.eigenspace.step(frame, label)
        belief, events = self.filter.step(label, eig, model)
        ver = self.verifier.step(frame, label, belief) if self.verifier is not None else None
        return StepOutput(label=label, eigenframe=eig, belief=belief, loop_events=events, model=model,
                          verification=ver)


def run_batch(frames: Iterable[Frame], cfg: PipelineConfig = PipelineConfig(),
              skip_rejected: bool = False) -> list[StepOutput]:
    """Run the pipeline over a frame sequence; with `skip_rejected`, bad frames are logged and dropped."""
    mapper = HierMapper(cfg)
    out: list[StepOutput] = []
    for frame in frames:
        try:
            out.append(mapper.step(frame))
        except FrameRejected as exc:
            if not skip_rejected:
                raise
            log.warning("%s", exc)
    return out
