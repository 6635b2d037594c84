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
republishes from seq 0 (downstream drops the duplicates); to the burst gate below that history is a
burst, so the recomputing starts once the liveliness token is up, about 0.16 s after the catch-up.

Bursts (`BurstGate`): while beliefs arrive faster than `defer_above_hz` (200 Hz by default, above
any laser's scan rate: a replay faster than real time, or a catch-up), the stage holds its queue
instead of verifying in the gaps of the frame → belief path, and works it off when the burst ends (no
belief for about 0.16 s) or when the backlog reaches `defer_max_backlog` frames. SCHED_IDLE alone
still cost a `--rate max` replay throughput (the ICP ran in every idle gap of the pipeline, evicting
the hot stages' caches and starving verify's own zenoh threads); the verifications come out in the
same order with the same values, only later (docs/services.md, "Verify holds bursts").

With `verify.enabled: false` in the pipeline config the process runs but publishes nothing (the
offline pipeline then has no verifications either); diag `verify_enabled` says which.

Diag counters: `verify_enabled`, `verified` (frames with a claim checked: node_id != -1),
`verify_ms_total` (CPU time of `Verifier.step`, ms), `belief_seq` (newest belief received) and
`lag_frames` (belief_seq − last verified seq: how far the verifier trails the filter), `bursts_deferred`
(holds begun) and `deferred_ms_total` (wall time held).
"""

from __future__ import annotations

import logging
import time
from typing import Any

from pydantic import Field

from hiermap.types import NO_NODE
from schemas import messages as m
from services.burst import BurstGate
from services.common import VehicleGuard, load_pipeline_config
from services.settings import ServiceSettings
from services.stage import Input, StageLogic, StageRuntime

log = logging.getLogger(__name__)


class VerifySettings(ServiceSettings):
    """The common settings with a larger inbox: the verifier may trail the beliefs by many frames."""

    queue_size: int = Field(
        300_000, ge=16, description="Bounded inbox (3 samples per frame): the backlog verify may trail by."
    )

    defer_above_hz: float = Field(
        200.0,
        ge=0,
        description="Hold the queue while beliefs arrive faster than this (a replay faster than real "
        "time) and verify when the burst ends; 0: never hold.",
    )
    defer_max_backlog: int = Field(
        10_000, ge=1, description="Verify anyway once this many frames wait (bounds a held queue)."
    )


class VerifyStage(StageLogic):
    name = "verify"

    def __init__(self, settings: VerifySettings, keys: Any):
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
        self.gate = BurstGate(settings.defer_above_hz, settings.defer_max_backlog)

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
            self.gate.arrived()

    def ready(self, seq: int, parts: dict[str, Any]) -> bool:
        return not self.gate.hold(self.belief_seq - seq)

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
        runtime.diag.extra["bursts_deferred"] = self.gate.bursts
        runtime.diag.extra["deferred_ms_total"] = int(self.gate.held_s * 1e3)
