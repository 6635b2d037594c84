"""Cross-vehicle relocalization: a topological Bayes filter over ANOTHER vehicle's nodes (thesis §3.5,
eq 3.24–3.36, applied to a foreign map; loop hypotheses §3.6.6).

States: T^0 ("not in the other vehicle's map") and the foreign vehicle's candidate nodes
(`ForeignMap`). Per local frame:

1. prediction: at each of the LOCAL vehicle's node shifts, the local forward displacement Δ (metres
   travelled since the previous local node shift, from the local odometry via its labels) moves the
   mass along the foreign path, p(i|j, Δ) ∝ exp(−(Δ − (c_i − c_j))²/2σ²) banded to ±band·σ
   (`hiermap.bayes.motion.banded_node_prediction`, c = foreign node centres in foreign travelled
   metres); mass beyond the foreign map's end goes to T^0. T^0 ↔ mapped with rates per local metre
   (T^0 → mapped spread uniformly). No submap jump (eq 3.36): local submap shifts say nothing about
   the foreign chain;
2. update: the local frame's appearance vector (the pipeline's own `Eigenspace.preprocess`) is
   projected into the foreign eigenspace and scored per foreign node (`ForeignMap.node_loglik`);
   T^0 takes the foreign PCA density + `unmapped_offset`; weight = obs_weight · min(1, step/spacing);
3. log-sum-exp normalisation, MAP, top-k, confidence (mass of the best node ±1), hypotheses
   (`hiermap.bayes.hypotheses.HypothesisTracker`), events tagged `matched_vehicle`;
4. verification (`cfg.verify.enabled`, not in the thesis): the claim is registered against the
   peer's stored scans (`hiermap.fleet.verify.CrossVerifier`; the peer's frames come with
   `add_foreign_frame`). A registration with score >= `verified_min_score` makes the belief name the
   verified node with confidence 0.5 + 0.5·score·rms_floor_m (in [0.5, 1]); otherwise the filter's
   claim stays with half its confidence (in [0, 0.5]): verified claims rank above every appearance-
   only one. Cross loops then come from the hypothesis tracker (`HypothesisTracker`, reused) fed
   with the VERIFIED claims only — the registered node when its score >= `confirm_min_score`, else
   no claim: opened at the first such frame, confirmed after `verified_confirm_m` of such frames
   naming the hypothesis node (± `consistency_nodes`), rejected after `reject_m` without; the
   appearance tracker above then only shapes the support factor of the unverified confidence.

A newer foreign model/labels may arrive between any two frames; new foreign nodes enter with zero mass.
Deterministic: the same frames, labels and foreign map updates in the same order give the same output.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from hiermap.alignment import AlignmentConfig
from hiermap.bayes.hypotheses import HypothesisParams, HypothesisTracker
from hiermap.bayes.motion import banded_node_prediction
from hiermap.bayes.ranking import rank_nodes
from hiermap.eigenspace import Eigenspace, EigenspaceConfig
from hiermap.errors import InputError
from hiermap.fleet.config import CrossLocConfig
from hiermap.fleet.foreign import ForeignMap
from hiermap.fleet.verify import CrossVerifier
from hiermap.segmentation import FrameRejected
from hiermap.types import NO_NODE, Belief, EigenModel, Frame, Label, LoopEvent, Verification

TINY = 1e-300


class CrossVehicleLocalizer:
    """Posterior over T^0 and a foreign vehicle's nodes for the local frames (one object, one `step`)."""

    def __init__(self, cfg: CrossLocConfig = CrossLocConfig(),
                 eigenspace: EigenspaceConfig = EigenspaceConfig(),
                 alignment: AlignmentConfig = AlignmentConfig()) -> None:
        self.cfg = cfg
        self._space = Eigenspace(eigenspace, alignment)  # only its preprocessing is used
        self.foreign: ForeignMap | None = None
        self._p = np.ones(1)
        self._last_seq: int | None = None
        self._travel: float | None = None
        self._last_shift_m = 0.0
        self._hyp = HypothesisTracker(HypothesisParams(cfg.open_threshold, cfg.hold_threshold, cfg.confirm_m,
                                                       cfg.reject_m, cfg.consistency_nodes))
        self.verifier = CrossVerifier(cfg.verify) if cfg.verify.enabled else None
        # cross loops with verification: D's tracker fed with the verified claims only (see _verified)
        self._vhyp = HypothesisTracker(HypothesisParams(0.0, 0.0, cfg.verified_confirm_m, cfg.reject_m,
                                                        cfg.consistency_nodes))
        self.last_verification: Verification | None = None  # of the last step (None: verify off)

    # ---- the foreign map ---------------------------------------------------------------------------
    def _peer(self, vehicle: str) -> ForeignMap:
        if self.foreign is None:
            self.foreign = ForeignMap(vehicle)
        elif self.foreign.vehicle != vehicle:
            raise InputError(f"this localizer follows {self.foreign.vehicle!r}'s map, got an update of "
                             f"{vehicle!r}; use one CrossVehicleLocalizer per peer")
        return self.foreign

    def update_foreign_map(self, vehicle: str, model: EigenModel | None = None,
                           labels: Sequence[Label] = (), frames: Sequence[Frame] = ()) -> None:
        """Feed the peer's frames (any order, for verification), its newer labels (seq order; already
        seen seqs are skipped) and/or model."""
        self._peer(vehicle)
        for frame in frames:
            self.add_foreign_frame(vehicle, frame)
        for lab in labels:
            self.add_foreign_label(vehicle, lab)
        if model is not None:
            self._peer(vehicle).set_model(model)

    def add_foreign_label(self, vehicle: str, label: Label) -> None:
        """One peer label (seq order, no gaps: InputError on a node id jump; duplicates ignored)."""
        self._peer(vehicle).add_label(label)
        if self.verifier is not None:
            self.verifier.add_peer_label(label)

    def add_foreign_frame(self, vehicle: str, frame: Frame) -> None:
        """One peer frame (its scan is stored for verification once its label arrived; ignored when
        verification is off; duplicates ignored)."""
        self._peer(vehicle)
        if self.verifier is not None:
            self.verifier.add_peer_frame(frame)

    # ---- one local frame ---------------------------------------------------------------------------
    def step(self, frame: Frame, own_label: Label) -> tuple[Belief, tuple[LoopEvent, ...]]:
        """Cross belief (node ids are the PEER's) and cross loop events for one local frame."""
        seq = int(frame.seq)
        if self._last_seq is not None and seq <= self._last_seq:
            raise FrameRejected(seq, f"seq {seq} <= last accepted {self._last_seq} (duplicate/out of order)")
        if own_label.seq != seq:
            raise FrameRejected(seq, f"own label seq {own_label.seq} does not match frame seq {seq}")
        peer = self.foreign
        usable = peer is not None and peer.model is not None and peer.n_nodes > 0
        s = self._space.preprocess(frame)
        w = peer.project(s) if usable else None  # raises InputError on a dimension mismatch
        cfg = self.cfg
        self._last_seq = seq
        travel = float(own_label.travelled_m)
        step_m = 0.0 if self._travel is None else max(0.0, travel - self._travel)
        self._travel = travel
        p = self._p
        if usable:
            n = peer.n_nodes
            if n > p.shape[0] - 1:
                p = np.concatenate([p, np.zeros(n - (p.shape[0] - 1))])
            centres, end_m, _ = peer.tables()
            if own_label.node_shift and p[1:].any():
                moved, left = banded_node_prediction(p[1:], centres, end_m, travel - self._last_shift_m,
                                                     cfg.motion_sigma_m, cfg.band_sigmas)
                p = np.concatenate([[p[0] + left], moved])
            enter = min(1.0, cfg.p_enter_per_m * step_m) * p[0]
            leave = min(1.0, cfg.p_leave_per_m * step_m) * p[1:]
            p = p.copy()
            p[0] += leave.sum() - enter
            p[1:] += enter / n - leave
            logp = np.log(np.maximum(p, TINY))
            weight = cfg.obs_weight * min(1.0, step_m / cfg.evidence_spacing_m)
            if weight > 0:
                logp[0] += weight * (peer.background_loglik(w, cfg.var_floor) + cfg.unmapped_offset)
                logp[1:] += weight * peer.node_loglik(w, cfg.node_appearance, cfg.exemplar_var_scale,
                                                      cfg.var_floor)
            q = np.exp(logp - np.max(logp))
            p = q / q.sum()
        if own_label.node_shift:
            self._last_shift_m = travel
        self._p = p
        return self._belief(frame, own_label, step_m)

    def _belief(self, frame: Frame, label: Label, step_m: float) -> tuple[Belief, tuple[LoopEvent, ...]]:
        cfg, p = self.cfg, self._p
        n = p.shape[0] - 1
        best, best_sub, conf, topk = NO_NODE, NO_NODE, 0.0, ()
        if n > 0:
            best, topk, conf = rank_nodes(p, cfg.top_k)
            best_sub = self.foreign.submap_of(best)
        relocalized = n > 0 and conf >= cfg.relocalize_min_mass
        state, hnode, events = self._hyp.step(int(label.seq), label.node_id, best, best_sub, conf, step_m)
        if cfg.support_scale_m > 0:
            support = self._hyp.support_m if state in ("open", "confirmed") else 0.0
            conf *= 1.0 - float(np.exp(-(support + step_m) / cfg.support_scale_m))
        peer = self.foreign.vehicle if self.foreign is not None else ""
        events = tuple(dataclasses.replace(e, matched_vehicle=peer) for e in events)
        if relocalized:
            node, sub, prob = best, best_sub, float(p[1 + best])
        else:
            node, sub, prob = NO_NODE, NO_NODE, float(p[0])
        belief = Belief(seq=int(label.seq), node_id=node, submap_id=sub, prob=prob, p_unmapped=float(p[0]),
                        relocalized=bool(relocalized), topk=topk, hypothesis=state, hypothesis_node=hnode,
                        confidence=conf)
        if self.verifier is None:
            return belief, events
        ver = self.verifier.step(frame, belief)
        self.last_verification = ver
        return self._verified(belief, ver, label, step_m, n)

    def _verified(self, belief: Belief, ver: Verification, label: Label, step_m: float, n: int
                  ) -> tuple[Belief, tuple[LoopEvent, ...]]:
        """The belief and cross loop events given this frame's verification (verify on)."""
        cfg, p = self.cfg, self._p
        vconf = 0.5 + 0.5 * min(1.0, float(ver.score) * cfg.verify.rms_floor_m)
        strong = ver.node_id >= 0 and ver.score >= cfg.confirm_min_score
        state, hnode, events = self._vhyp.step(int(label.seq), label.node_id,
                                               int(ver.node_id) if strong else NO_NODE,
                                               int(ver.submap_id) if strong else NO_NODE,
                                               vconf if strong else 0.0, step_m)
        peer = self.foreign.vehicle if self.foreign is not None else ""
        events = tuple(dataclasses.replace(e, matched_vehicle=peer) for e in events)
        if ver.node_id >= 0 and ver.score >= cfg.verified_min_score:
            # a verified claim (the MAP node, a chain neighbour or a global match) ranks above every
            # appearance-only one: confidence in [0.5, 1] by the ICP score (max 1 / rms_floor_m)
            vprob = float(p[1 + ver.node_id]) if ver.node_id < n else 0.0
            belief = dataclasses.replace(belief, node_id=int(ver.node_id), submap_id=int(ver.submap_id),
                                         prob=vprob, relocalized=True, confidence=vconf)
        else:  # not verified: the filter's claim, its confidence in [0, 0.5]
            belief = dataclasses.replace(belief, confidence=0.5 * belief.confidence)
        belief = dataclasses.replace(belief, hypothesis=state, hypothesis_node=hnode)
        return belief, events
