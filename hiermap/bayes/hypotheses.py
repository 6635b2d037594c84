"""Loop-closure hypotheses and the batch decision (thesis §3.6.6, Fig 3.26–3.36; method.md §3 Decision).

A frame whose best mapped node holds enough posterior mass opens a hypothesis on that node. The
filter then tracks it: while the best node stays consistent with the hypothesis (within
`consistency_nodes` of the hypothesised node, which follows the vehicle) and its mass stays above
`hold_threshold`, supporting travel accumulates; `confirm_m` of support confirms the loop (the batch
decision). Conflicting frames (another place, or the mass falling to T^0) accumulate conflict travel;
`reject_m` of it rejects an open hypothesis (Fig 3.30–3.32: a transient conflict is tolerated) or
ends a confirmed one silently. Distances are travelled metres, so dense and sparse logs behave alike.
"""

from __future__ import annotations

from dataclasses import dataclass

from hiermap.types import NO_NODE, LoopEvent


@dataclass
class HypothesisParams:
    open_threshold: float
    hold_threshold: float
    confirm_m: float
    reject_m: float
    consistency_nodes: int


class HypothesisTracker:
    """State machine none → open → confirmed | rejected (one `step` per frame)."""

    def __init__(self, params: HypothesisParams) -> None:
        self.p = params
        self.state = "none"
        self.node = NO_NODE
        self.submap = NO_NODE
        self._support_m = 0.0
        self._conflict_m = 0.0
        self._conf_sum = 0.0
        self._conf_n = 0

    def step(self, seq: int, query_node: int, best_node: int, best_submap: int, confidence: float,
             step_m: float) -> tuple[str, int, tuple[LoopEvent, ...]]:
        """Advance with this frame's best mapped node; returns (state, hypothesis node, events)."""
        p = self.p
        if self.state == "rejected":
            self.state, self.node = "none", NO_NODE
        events: list[LoopEvent] = []
        if self.state == "none":
            if best_node != NO_NODE and confidence >= p.open_threshold:
                self.state, self.node, self.submap = "open", best_node, best_submap
                self._support_m, self._conflict_m = 0.0, 0.0
                self._conf_sum, self._conf_n = confidence, 1
                events.append(LoopEvent(seq, "opened", query_node, best_node, best_submap, confidence))
            return self.state, self.node, tuple(events)
        consistent = (best_node != NO_NODE and abs(best_node - self.node) <= p.consistency_nodes
                      and confidence >= p.hold_threshold)
        if consistent:
            self.node, self.submap = best_node, best_submap
            self._support_m += step_m
            self._conflict_m = 0.0
            self._conf_sum += confidence
            self._conf_n += 1
        else:
            self._conflict_m += step_m
        mean_conf = self._conf_sum / max(self._conf_n, 1)
        if self.state == "open":
            if self._support_m >= p.confirm_m:
                self.state = "confirmed"
                events.append(LoopEvent(seq, "confirmed", query_node, self.node, self.submap, mean_conf))
            elif self._conflict_m >= p.reject_m:
                self.state = "rejected"
                events.append(LoopEvent(seq, "rejected", query_node, self.node, self.submap, mean_conf))
        elif self.state == "confirmed" and self._conflict_m >= p.reject_m:
            self.state, self.node = "none", NO_NODE
        return self.state, self.node, tuple(events)

    @property
    def support_m(self) -> float:
        return self._support_m
