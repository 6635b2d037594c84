"""Verified confirmation of cross loops: no cross loop is confirmed without a scan registration.

The hypothesis tracker (`hiermap.bayes.hypotheses`, thesis §3.6.6) confirms a loop after `confirm_m`
of travel consistent with the filter's best node — appearance alone. `ConfirmationGate` sits behind it
and lets a "confirmed" event through only when, while the hypothesis was open or confirmed, at least
one frame's geometric verification (`hiermap.fleet.verify.CrossVerifier`) named the hypothesis node
(within `consistency_nodes`) with an ICP score of at least `min_score`. A confirmation without one is
held: it is published at the first later frame that verifies while the tracker still holds the
hypothesis confirmed (event seq = that frame), or it ends as "rejected" when the tracker drops it.
A confirmation at a frame that verifies names the registered node (the geometric evidence; the
tracker's node may be its chain neighbour), else the tracker's node.
While held, the belief reports the hypothesis as "open". "opened" and "rejected" pass unchanged.
"""

from __future__ import annotations

import dataclasses

from hiermap.types import NO_NODE, LoopEvent, Verification


class ConfirmationGate:
    """Holds back unverified cross loop confirmations (one `step` per frame, after the tracker's)."""

    def __init__(self, min_score: float, consistency_nodes: int) -> None:
        self.min_score = float(min_score)
        self.consistency_nodes = int(consistency_nodes)
        self._verified = False
        self._held: LoopEvent | None = None

    def step(self, seq: int, query_node: int, state: str, hyp_node: int, hyp_submap: int,
             events: tuple[LoopEvent, ...], ver: Verification) -> tuple[str, tuple[LoopEvent, ...]]:
        """The tracker's (state, events) of this frame → the gated (state, events)."""
        ok = (hyp_node != NO_NODE and ver.node_id >= 0 and ver.score >= self.min_score
              and abs(int(ver.node_id) - int(hyp_node)) <= self.consistency_nodes)
        out: list[LoopEvent] = []
        for e in events:
            if e.kind == "opened":
                self._verified, self._held = False, None
                out.append(e)
            elif e.kind == "confirmed":
                if ok:  # verified at this frame: the event names the registered node
                    out.append(dataclasses.replace(e, matched_node=int(ver.node_id),
                                                   matched_submap=int(ver.submap_id)))
                elif self._verified:
                    out.append(e)
                else:
                    self._held = e
            else:  # rejected
                self._held = None
                out.append(e)
        if ok and state in ("open", "confirmed"):
            self._verified = True
        held = self._held
        if held is not None and state == "confirmed" and self._verified:
            out.append(LoopEvent(int(seq), "confirmed", int(query_node), int(ver.node_id), int(ver.submap_id),
                                 held.confidence, held.matched_vehicle))
            self._held = None
        elif held is not None and state != "confirmed":
            out.append(LoopEvent(int(seq), "rejected", int(query_node), held.matched_node,
                                 held.matched_submap, held.confidence, held.matched_vehicle))
            self._held = None
        return ("open" if self._held is not None else state), tuple(out)
