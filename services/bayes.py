"""Bayes service: Label + EigenFrame (+ EigenModel at rebuilds) → Belief, LoopEvents (thesis §3.5).

Inputs `<p>/<v>/label`, `<p>/<v>/eigen/frame` and `<p>/<v>/eigen/model`, joined on seq. The model is
an optional part: an eigenframe whose `model_version` is newer than the filter's model means a
rebuild happened at this seq, so the seq waits for the model of that version (the eigenspace stage
publishes it at the same seq). Outputs `<p>/<v>/belief` and `<p>/<v>/loop`; queryable
`<p>/<v>/query/node` answers where the vehicle is now (`NodeQueryReply`).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import zenoh

from schemas import messages as m
from schemas.base import trusted
from services import wire
from services.common import VehicleGuard, load_pipeline_config
from services.settings import ServiceSettings
from services.stage import Input, StageLogic, StageRuntime

log = logging.getLogger(__name__)


class BayesStage(StageLogic):
    name = "bayes"

    def __init__(self, settings: ServiceSettings, keys: Any):
        from hiermap.bayes import TopologicalFilter

        self.keys = keys
        self.vehicle = settings.vehicle
        self.filter = TopologicalFilter(load_pipeline_config(settings.pipeline_config).bayes)
        self.guard = VehicleGuard(settings.vehicle)
        self.model_version = 0
        self.latest: Any = None  # last Belief message
        self.n_loops: dict[str, int] = {"opened": 0, "confirmed": 0, "rejected": 0}
        self.relocalized = 0

    def inputs(self) -> dict[str, Input]:
        return {
            "label": Input(self.keys.label, m.Label),
            "eigenframe": Input(self.keys.eigen_frame, m.EigenFrame),
            "model": Input(self.keys.eigen_model, m.EigenModel),
        }

    def outputs(self) -> dict[str, str]:
        return {"loop": self.keys.loop, "belief": self.keys.belief}

    def required(self) -> tuple[str, ...]:
        return ("label", "eigenframe")

    def ready(self, seq: int, parts: dict[str, Any]) -> bool:
        version = parts["eigenframe"].model_version
        if version <= self.model_version:
            return True
        model = parts.get("model")
        return model is not None and model.version == version

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        eig = parts["eigenframe"]
        model = parts.get("model")
        if model is not None and model.version != eig.model_version:
            model = None  # a model at this seq that the eigenframe does not use (cannot happen upstream)
        belief, events = self.filter.step(
            parts["label"].to_core(), eig.to_core(), None if model is None else model.to_core()
        )
        if model is not None:
            self.model_version = model.version
        with trusted():  # our own outputs from the core: every consumer validates them when decoding
            out: list[tuple[str, Any]] = [
                ("loop", m.LoopEvent.from_core(e, vehicle=self.vehicle)) for e in events
            ]
            msg = m.Belief.from_core(belief, vehicle=self.vehicle)
        for e in events:
            self.n_loops[e.kind] = self.n_loops.get(e.kind, 0) + 1
        self.relocalized += int(belief.relocalized)
        self.latest = msg
        out.append(("belief", msg))
        return out

    def setup(self, runtime: StageRuntime) -> None:
        assert runtime.session is not None
        self._runtime = runtime
        self._node_q = runtime.session.declare_queryable(
            self.keys.query_node, self._on_node_query, complete=True
        )
        runtime.diag.extra["loops"] = self.n_loops
        runtime.diag.extra["relocalized"] = 0

    def idle(self, runtime: StageRuntime) -> None:
        runtime.diag.extra["relocalized"] = self.relocalized

    def _on_node_query(self, query: zenoh.Query) -> None:
        b = self.latest
        if b is None:
            query.reply_err(f"{self.vehicle}: no belief yet (no frame processed)")
            return
        reply = m.NodeQueryReply(
            vehicle=self.vehicle,
            seq=b.seq,
            stamp_s=time.time(),
            node_id=b.node_id,
            submap_id=b.submap_id,
            prob=b.prob,
            relocalized=b.relocalized,
        )
        payload, encoding = wire.encode(reply)
        query.reply(self.keys.query_node, payload, encoding=encoding)
