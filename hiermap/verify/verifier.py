"""Geometric verification of the topological filter's claim, one frame at a time (`hiermap.verify`).

Not part of the thesis: Chen's filter (§3.5) names a mapped node from appearance alone, and its
posterior is a poor confidence when places alias. `Verifier.step(frame, label, belief)` runs after
the filter on every frame, in seq order:

1. when `belief.relocalized`, the candidates are, per node, the `frames_per_node` stored frames
   nearest in appearance (sorted-range quantiles, `store.descriptor`) of each of the belief's top-k
   nodes (`candidates="topk"`, default: 3 nodes × 4 frames), or of the MAP node (`"map"`), or, in
   all, among the MAP node and its two chain neighbours (`"neighbours"`: the filter is often one
   node off),
   always only frames whose travel lies more than `exclusion_m` behind the current frame; on every
   frame (relocalized or not) also the `global_frames` stored frames nearest in appearance across the
   whole store (`ScanStore.nearest_global`), so a wrong MAP node can be recovered. They are
   registered to the current scan together (`register.register_top`, ICP; the candidates and the
   coarse starts: `candidates`); the best registration names the verified node and frame;
2. the verified confidence is the ICP score × a corridor factor × the inlier-spread factor (both in
   `register`) × the free-space consistency of the two scans (`freespace`: points of one scan the
   registration puts where the other's beams saw through) × the odometric heading consistency
   (`factors.heading_factor`: the registration's rotation against the two frames' dead-reckoned
   headings, with a tolerance that grows with the travel between them), optionally times the prior of the
   named node (`confidence`): the filter's posterior, floored at `global_prior` when the global
   search is on (`global_confidence`); with `refine_top` > 1 the highest such confidence names it
   (`pick`);
3. the verified claim names the stored frame nearest to the registered pose among the matched
   frame's stretch of the same pass (`nearest`: the registration composed with the dead-reckoned
   poses of the frames within `nearest_chain_m`), and the confidence is multiplied by a box factor
   that drops a registration putting the sensor farther than `nearest_radius_m` /
   `nearest_heading_rad` from every frame of that stretch;
4. a confident match is propagated (`propagate`): for the next `propagate_gap` frames the stored
   frames nearest to the pose it predicts (∘ odometry) are candidates too, started at that pose;
5. heading-drift tracking (`drift`, `passes`; our addition): the confident matches so far fit the
   odometric heading drift along the travel; where that model is informative, the heading factor
   checks the rotation against the drift-corrected odometric heading change, and a position factor
   checks the registration's translation against the drift-corrected dead reckoning between the two
   frames (`factors`); this frame's confident match (its confidence without those two factors and
   without the context factor) then teaches the model; the model's hypothesis is itself tested
   (module `drift_monitor`, switch `drift_monitor`: a CUSUM over the refusals of confident
   matches; on an alarm the branch choice is re-fitted from the recent matches and kept when it
   explains more of them);
6. the multi-scan context check (`context`; ours; `context_check`, off by default: on top of drift
   tracking it lowered ACES's and Infinite Corridor's recall@100%P): the refined registrations'
   confidence × a factor from the free-space consistency of the last `context_m` of scans (placed by
   a scan-matched local chain) with the stored scans around the matched frame, applied lazily to
   those that could win (`pick`);
7. the current frame is stored under its own node (`label.node_id`) for later frames, with its polar
   profile (free space), dead-reckoned pose and local-chain pose (the dead-reckoned one with the
   context check off).

Bad input (duplicate/out-of-order seq, label/belief seq differing from the frame's) raises
`FrameRejected` before any state changes. The stage is deterministic (no randomness, stable sorts).
"""

from __future__ import annotations

import numpy as np

from hiermap.se2 import wrap_angle
from hiermap.segmentation import FrameRejected
from hiermap.types import NO_NODE, Belief, Frame, Label, Verification
from hiermap.verify.candidates import claim_candidates, coarse_starts, global_candidates, posteriors
from hiermap.verify.config import VerifyConfig
from hiermap.verify.context import chain_pose
from hiermap.verify.drift_branches import DriftHypotheses
from hiermap.verify.drift_monitor import MonitoredDrift, PositionJudge
from hiermap.verify.factors import Query, fused_heading
from hiermap.verify.freespace import polar_profile
from hiermap.verify.nearest import nearest_in_chain
from hiermap.verify.passes import CorrectedOdometry
from hiermap.verify.pick import pick
from hiermap.verify.propagate import Anchor, predicted_starts, propagated_candidates
from hiermap.verify.register import register_top
from hiermap.verify.store import ScanStore, descriptor, points


class Verifier:
    """Stores every frame's scan per node and verifies the filter's claim by ICP (one `step`)."""

    def __init__(self, cfg: VerifyConfig = VerifyConfig()) -> None:
        self.cfg = cfg
        self.store = ScanStore(cfg)
        self._last_seq: int | None = None
        self._node_submap: dict[int, int] = {}
        self._matched_index = -1
        self._prev: Anchor | None = None  # the last confident match, propagated (hiermap.verify.propagate)
        self._n_steps = 0
        self._reg_conf = 0.0  # verified confidence of this frame's match before the box factor
        self._plain_conf = 0.0  # the same without the drift model's factors (then × the box factor)
        self.drift: DriftHypotheses | None = None  # heading-drift model (hiermap.verify.drift)
        self._codom: CorrectedOdometry | None = None  # drift-corrected dead reckoning (hiermap.verify.passes)
        if cfg.drift_tracking:
            self._codom = CorrectedOdometry(self.store)
            drift_args = dict(
                knot_m=cfg.drift_knot_m, rate_prior_rad_per_m=cfg.drift_rate_prior_rad_per_m,
                drift_walk_rad_per_sqrt_m=cfg.drift_walk_rad_per_sqrt_m, rate_walk=cfg.drift_rate_walk,
                meas_std_rad=cfg.drift_meas_std_rad, max_std_rad=cfg.drift_max_std_rad,
                gate_max_rad=cfg.drift_gate_rad)
            if cfg.drift_monitor:
                self.drift = MonitoredDrift(
                    cfg.drift_hypotheses, p_refuse_ok=cfg.drift_monitor_p0,
                    p_refuse_wrong=cfg.drift_monitor_p1, false_alarm=cfg.drift_monitor_alpha,
                    history=cfg.drift_monitor_history, margin=cfg.drift_monitor_margin,
                    judge=PositionJudge(self._codom, cfg), **drift_args)
            else:
                self.drift = DriftHypotheses(cfg.drift_hypotheses, **drift_args)

    def _check(self, frame: Frame, label: Label, belief: Belief) -> None:
        seq = int(frame.seq)
        if self._last_seq is not None and seq <= self._last_seq:
            raise FrameRejected(seq, f"seq {seq} <= last verified {self._last_seq} (duplicate/out of order)")
        if label.seq != seq or belief.seq != seq:
            raise FrameRejected(seq, f"label seq {label.seq} / belief seq {belief.seq} differ from frame seq "
                                     f"{seq}; pass the label and belief of this frame")
        if label.node_id < 0:
            raise FrameRejected(seq, f"label.node_id={label.node_id}: every labelled frame belongs to a node")
        if np.asarray(frame.ranges_m).ndim != 1:
            raise FrameRejected(seq, f"ranges_m must be 1-D, got shape {np.asarray(frame.ranges_m).shape}")

    def step(self, frame: Frame, label: Label, belief: Belief) -> Verification:
        """Verify `belief`'s claim at `frame` (label and belief of the same seq); then store the frame."""
        self._check(frame, label, belief)
        cfg = self.cfg
        self._last_seq = int(frame.seq)
        desc = descriptor(frame, cfg.descriptor_size, cfg.descriptor_clip_m)
        pts = points(frame, cfg.max_stored_points, cfg.max_point_range_m)
        prof = None
        if cfg.freespace_power > 0:
            prof = polar_profile(frame, cfg.freespace_bins, cfg.freespace_no_return_m)
        ver = Verification(seq=int(frame.seq))
        max_travel_m = label.travelled_m - cfg.exclusion_m
        claim = bool(belief.relocalized and belief.node_id >= 0)
        odom = np.asarray(label.odom_pose, np.float64)
        q = Query(cfg, self.store, odom, float(label.travelled_m), max_travel_m, prof,
                  chain_pose(self.store, pts, odom, cfg), self.drift, self._codom)
        self._reg_conf = self._plain_conf = 0.0
        if claim or cfg.global_frames > 0 or self._prev is not None:
            ver = self._verify(q, belief, claim, desc, pts)
        matched = ver.node_id >= 0 and ver.matched_seq >= 0
        self._n_steps += 1
        if cfg.propagate_frames > 0 and matched and self._reg_conf >= cfg.propagate_min_conf:
            self._prev = Anchor(self._matched_index, np.asarray(ver.T_matched_scan, np.float64), odom,
                                self._n_steps)
        elif self._prev is not None and self._n_steps - self._prev.step >= cfg.propagate_gap:
            self._prev = None
        if self.drift is not None and matched and self._plain_conf >= cfg.drift_min_conf:
            j = self._matched_index
            m = float(wrap_angle(odom[2] - self.store.odom_heading_of(j) - ver.T_matched_scan[2]))
            n_before, switches = self.drift.n_measurements, self.drift.n_switches
            T = ver.T_matched_scan
            self.drift.add(q.travel_m, self.store.travelled_m[j], m, (len(self.store), j, T[0], T[1]))
            if self._codom is not None and (self.drift.split or self.drift.n_measurements != n_before
                                            or self.drift.n_switches != switches):
                self._codom.refresh(self.drift)
        self.store.add(frame.seq, label.node_id, label.travelled_m, desc, pts, prof, float(odom[2]),
                       (float(odom[0]), float(odom[1])), q.chain)
        if self._codom is not None:
            self._codom.append(self.drift)
        self._node_submap.setdefault(int(label.node_id), int(label.submap_id))
        return ver

    def _verify(self, q: Query, belief: Belief, claim: bool, desc: np.ndarray, pts: np.ndarray
                ) -> Verification:
        """Candidates → one ICP batch → pick → nearest stored frame and box factor (steps 2–7)."""
        cfg, store, max_travel_m = self.cfg, self.store, q.max_travel_m
        src = pts
        if len(src) > cfg.max_source_points:
            src = src[np.round(np.linspace(0.0, len(src) - 1, cfg.max_source_points)).astype(np.int64)]
        idx, owner = claim_candidates(store, cfg, belief, max_travel_m, desc) if claim else ([], [])
        if cfg.global_confidence == "max":
            owner = [(n, max(p, cfg.global_prior) if cfg.global_frames > 0 else p) for n, p in owner]
        init: dict[int, np.ndarray] = {}  # candidate position -> predicted pose (ICP start)
        prop: set[int] = set()  # candidate positions of the propagated frames
        if self._prev is not None:
            pi, po, pp = propagated_candidates(store, self._prev, q.pose, posteriors(belief), cfg,
                                               max_travel_m, idx)
            prop = set(range(len(idx), len(idx) + len(pi)))
            if cfg.propagate_init:
                init = {len(idx) + k: p for k, p in enumerate(pp)}
            idx, owner = idx + pi, owner + po
        if cfg.global_frames > 0:
            gi, go = global_candidates(store, cfg, belief, max_travel_m, desc, idx)
            idx, owner = idx + gi, owner + go
        starts = coarse_starts(store, cfg, idx, q.travel_m, float(q.pose[2]))
        init_xy = None
        if init and idx:
            starts, init_xy = predicted_starts(starts, init, len(idx), cfg)
        regs = register_top(src, [store.points_of(i) for i in idx], cfg,
                            [store.normals_of(i) for i in idx], cfg.refine_top, starts,
                            init_xy, sorted(prop) if cfg.propagate_refine else ()) if idx else []
        reg, conf, self._plain_conf = pick(q, regs, idx, owner, pts, belief)
        if reg is None:  # the named node has no usable stored frame outside the exclusion window
            if not claim:
                return Verification(seq=int(belief.seq))
            return Verification(seq=int(belief.seq), node_id=int(belief.node_id),
                                submap_id=int(belief.submap_id))
        i = idx[reg.index]
        node, prob = owner[reg.index]
        pose = reg.pose
        self._reg_conf = float(conf)
        if cfg.nearest_chain_m > 0 or cfg.nearest_box_decay > 0:
            w, odom_w = store.odom_window(i, cfg.nearest_chain_m, max_travel_m)
            reg_pose = fused_heading(q, i, reg.pose) if cfg.drift_box_reg_std_rad > 0 else reg.pose
            odom_i = store.odom_of(i)
            codom = self._codom
            if cfg.nearest_drift_corrected and codom is not None:
                odom_w, odom_i = codom.corrected_of(w), codom.corrected_of(np.array([i]))[0]
            i2, pose, ratio = nearest_in_chain(w, odom_w, i, odom_i, reg_pose,
                                               cfg.nearest_radius_m, cfg.nearest_heading_rad)
            if i2 != i:
                i = i2
                node = store.node_of(i)
            if cfg.nearest_box_decay > 0:
                box = float(np.exp(-(max(0.0, ratio - 1.0) / cfg.nearest_box_decay) ** 2))
                conf *= box
                self._plain_conf *= box
        self._matched_index = i
        submap = (int(belief.submap_id) if claim and node == belief.node_id
                  else self._node_submap.get(node, NO_NODE))
        return Verification(seq=int(belief.seq), node_id=node, submap_id=submap,
                            matched_seq=store.seqs[i], T_matched_scan=pose,
                            inlier_ratio=reg.inlier_ratio, rms_m=reg.rms_m,
                            score=reg.score, confidence=float(conf))
