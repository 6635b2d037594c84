"""Wire messages of the topological Bayes filter (thesis §3.5-3.6): Belief, LoopEvent, and the
`query/node` reply NodeQueryReply."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from hiermap import types as core
from schemas.base import WireMessage
from schemas.fields import Arr, Name
from schemas.msg_common import (
    MAX_TOPK,
    PROB_TOL,
    NodeId,
    Prob,
    Seq,
    VehicleName,
)


class Belief(WireMessage):
    """Per-frame output of the topological Bayes filter (§3.5): MAP node and its posterior, the mass
    of T^0 (unmapped), the top-k mapped alternatives (topk_node_ids (k,), topk_probs (k,), k <= 64)
    and the loop-hypothesis state."""

    SCHEMA = "hiermap.Belief"
    VERSION = 1
    DIM_CAPS = {"k": MAX_TOPK}

    vehicle: VehicleName
    seq: Seq
    node_id: NodeId
    submap_id: NodeId
    prob: Prob
    p_unmapped: Prob
    relocalized: bool
    topk_node_ids: Annotated[np.ndarray, Arr("int64", ("k",), ge=0)]
    topk_probs: Annotated[np.ndarray, Arr("float64", ("k",), ge=0.0, le=1.0 + PROB_TOL)]
    hypothesis: Literal["none", "open", "confirmed", "rejected"] = "none"
    hypothesis_node: NodeId = core.NO_NODE
    confidence: float = 0.0

    @classmethod
    def from_core(cls, b: core.Belief, *, vehicle: str = "ugv1") -> Belief:
        return cls(
            vehicle=vehicle,
            seq=b.seq,
            node_id=b.node_id,
            submap_id=b.submap_id,
            prob=float(b.prob),
            p_unmapped=float(b.p_unmapped),
            relocalized=bool(b.relocalized),
            topk_node_ids=np.array([p.node_id for p in b.topk], dtype=np.int64),
            topk_probs=np.array([p.prob for p in b.topk], dtype=np.float64),
            hypothesis=b.hypothesis,
            hypothesis_node=b.hypothesis_node,
            confidence=float(b.confidence),
        )

    def to_core(self) -> core.Belief:
        pairs = zip(self.topk_node_ids.tolist(), self.topk_probs.tolist(), strict=True)
        topk = tuple(core.NodeProb(n, p) for n, p in pairs)
        return core.Belief(
            seq=self.seq,
            node_id=self.node_id,
            submap_id=self.submap_id,
            prob=self.prob,
            p_unmapped=self.p_unmapped,
            relocalized=self.relocalized,
            topk=topk,
            hypothesis=self.hypothesis,
            hypothesis_node=self.hypothesis_node,
            confidence=self.confidence,
        )


class LoopEvent(WireMessage):
    """A loop-closure hypothesis event (§3.6.6): opened / confirmed / rejected."""

    SCHEMA = "hiermap.LoopEvent"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    kind: Literal["opened", "confirmed", "rejected"]
    query_node: NodeId
    matched_node: NodeId
    matched_submap: NodeId
    confidence: float
    matched_vehicle: Annotated[str, Name(allow_empty=True)] = ""

    @classmethod
    def from_core(cls, e: core.LoopEvent, *, vehicle: str = "ugv1") -> LoopEvent:
        return cls(
            vehicle=vehicle,
            seq=e.seq,
            kind=e.kind,
            query_node=e.query_node,
            matched_node=e.matched_node,
            matched_submap=e.matched_submap,
            confidence=float(e.confidence),
            matched_vehicle=e.matched_vehicle,
        )

    def to_core(self) -> core.LoopEvent:
        return core.LoopEvent(
            seq=self.seq,
            kind=self.kind,
            query_node=self.query_node,
            matched_node=self.matched_node,
            matched_submap=self.matched_submap,
            confidence=self.confidence,
            matched_vehicle=self.matched_vehicle,
        )


class NodeQueryReply(WireMessage):
    """Reply of the `query/node` queryable: where the vehicle is now. relocalized False means it is in
    new territory (T^0) and node_id is the node being built.

    The `verified_*` fields (defaults: none) carry the newest `Verification` of the vehicle, which
    trails the belief (the verify stage is off the hot path): its seq, the node it verified (-1:
    nothing verified) and its score; `hiermap query node` fills them from `<p>/<v>/verify`."""

    SCHEMA = "hiermap.NodeQueryReply"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    stamp_s: float
    node_id: NodeId
    submap_id: NodeId
    prob: Prob
    relocalized: bool
    verified_seq: Annotated[int, Field(ge=-1)] = -1
    verified_node_id: NodeId = core.NO_NODE
    verified_score: Annotated[float, Field(ge=0.0)] = 0.0

    @classmethod
    def from_core(cls, b: core.Belief, *, vehicle: str = "ugv1", stamp_s: float = 0.0) -> NodeQueryReply:
        return cls(
            vehicle=vehicle,
            seq=b.seq,
            stamp_s=stamp_s,
            node_id=b.node_id,
            submap_id=b.submap_id,
            prob=float(b.prob),
            relocalized=bool(b.relocalized),
        )
