"""Verify service: Frame + Label + Belief → Verification (geometric check of the filter's claim).

Inputs `<p>/<v>/frame` (the ingest's), `<p>/<v>/label` and `<p>/<v>/belief`, joined on seq; output
`<p>/<v>/verify` (`schemas.messages.Verification`, one per frame). The stage object is
`hiermap.verify.Verifier` (ICP of the current scan against the stored scans of the node the belief
names), stepped on every joined seq in seq order, exactly as `HierMapper.step` steps it, so the
outputs equal the offline pipeline's `StepOutput.verification`.

Off the hot path: bayes publishes beliefs at full rate and the ingest's credit window counts
beliefs only, so a slower verifier lags behind (it queues in its inbox, processes strictly in seq
order) instead of slowing the frame → belief path; it runs at nice 10 in SCHED_IDLE by default. Its inbox is
larger than the other stages' (`VerifySettings.queue_size`, 300,000 input samples = 100,000 frames
of backlog, about 100-300 MB at worst): a full inbox back-pressures zenoh, which would throttle the
whole pipeline to the verifier's pace. A frame the
segmenter rejected has no label and no belief: the chains jump over it and the joiner drops it, as
`run_batch(skip_rejected=True)` does. After kill -9 / restart it re-fetches the three inputs' history
from seq 0 (services/stage.py), rebuilds the verifier's store by recomputing every seq, and
republishes from seq 0 (downstream drops the duplicates).

With `verify.enabled: false` in the pipeline config the process runs but publishes nothing (the
offline pipeline then has no verifications either); diag `verify_enabled` says which.

Diag counters: `verify_enabled`, `verified` (frames with a claim checked: node_id != -1),
`verify_ms_total` (CPU time of `Verifier.step`, ms), `belief_seq` (newest belief received) and
`lag_frames` (belief_seq − last verified seq: how far the verifier trails the filter).
"""

from __future__ import annotations

import logging
import time
from typing import Any

from pydantic import Field

from hiermap.types import NO_NODE
from schemas import messages as m
from services.common import VehicleGuard, load_pipeline_config
from services.settings import ServiceSettings
from services.stage import Input, StageLogic, StageRuntime

log = logging.getLogger(__name__)


class VerifySettings(ServiceSettings):
    """The common settings with a larger inbox: the verifier may trail the beliefs by many frames."""

    queue_size: int = Field(
        300_000, ge=16, description="Bounded inbox (3 samples per frame): the backlog verify may trail by."
    )


class VerifyStage(StageLogic):
    name = "verify"

    def __init__(self, settings: ServiceSettings, keys: Any):
        from hiermap.verify import Verifier

        cfg = load_pipeline_config(settings.pipeline_config)
        self.keys = keys
        self.vehicle = settings.vehicle
        self.enabled = bool(cfg.verify.enabled)
        self.verifier = Verifier(cfg.verify)
        self.guard = VehicleGuard(settings.vehicle)
        self.verified = 0
        self.step_ms = 0.0
        self.belief_seq = -1
        self.last_seq = -1

    def inputs(self) -> dict[str, Input]:
        return {
            "frame": Input(self.keys.frame, m.Frame),
            "label": Input(self.keys.label, m.Label),
            "belief": Input(self.keys.belief, m.Belief),
        }

    def outputs(self) -> dict[str, str]:
        return {"verification": self.keys.verify}

    def validate(self, stream: str, msg: Any) -> None:
        if stream == "belief":
            self.belief_seq = max(self.belief_seq, int(msg.seq))

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        self.last_seq = seq
        if not self.enabled:
            return []
        frame, label, belief = (parts[k].to_core() for k in ("frame", "label", "belief"))
        t0 = time.thread_time()  # CPU time of this thread: a wall clock would count preemption (nice 10)
        ver = self.verifier.step(frame, label, belief)
        self.step_ms += (time.thread_time() - t0) * 1e3
        self.verified += int(ver.node_id != NO_NODE)
        return [("verification", m.Verification.from_core(ver, vehicle=self.vehicle))]

    def setup(self, runtime: StageRuntime) -> None:
        runtime.diag.extra["verify_enabled"] = int(self.enabled)
        self.idle(runtime)

    def idle(self, runtime: StageRuntime) -> None:
        runtime.diag.extra["verified"] = self.verified
        runtime.diag.extra["verify_ms_total"] = int(self.step_ms)
        runtime.diag.extra["belief_seq"] = self.belief_seq
        runtime.diag.extra["lag_frames"] = max(self.belief_seq - self.last_seq, 0)
