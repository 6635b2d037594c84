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
   registered to the current scan together (`register.register_best`, ICP); the best registration
   names the verified node and frame;
2. the verified confidence is the ICP score × a corridor factor × the inlier-spread factor (both in
   `register`) × the free-space consistency of the two scans (`freespace`: points of one scan the
   registration puts where the other's beams saw through) × the odometric heading consistency
   (`_heading_factor`: the registration's rotation against the two frames' dead-reckoned headings,
   with a tolerance that grows with the travel between them), optionally times the prior of the
   named node (`confidence`): the filter's posterior, floored at `global_prior` when the global
   search is on (`global_confidence`); with `refine_top` > 1 the highest such confidence names it;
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
   frames; this frame's confident match (its confidence without those two factors) then teaches the
   model;
6. the multi-scan context check (`context`; ours; `context_check`): the refined registrations'
   confidence × a factor from the free-space consistency of the last `context_m` of scans (placed by a
   scan-matched local chain) with the stored scans around the matched frame, applied lazily to those
   that could win;
7. the current frame is stored under its own node (`label.node_id`) for later frames, with its polar
   profile (free space), dead-reckoned pose and local-chain pose.

Bad input (duplicate/out-of-order seq, label/belief seq differing from the frame's) raises
`FrameRejected` before any state changes. The stage is deterministic (no randomness, stable sorts).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hiermap.lcai.poses import wrap_angle
from hiermap.segmentation import FrameRejected
from hiermap.types import NO_NODE, Belief, Frame, Label, Verification
from hiermap.verify.config import VerifyConfig
from hiermap.verify.context import chain_pose, context_check
from hiermap.verify.drift import DriftHypotheses
from hiermap.verify.freespace import erode, freespace_scored, polar_profile
from hiermap.verify.nearest import nearest_in_chain
from hiermap.verify.passes import CorrectedOdometry
from hiermap.verify.propagate import Anchor, predicted_starts, propagated_candidates
from hiermap.verify.register import Registration, initial_rotations, register_top
from hiermap.verify.store import ScanStore, descriptor, points


class Verifier:
    """Stores every frame's scan per node and verifies the filter's claim by ICP (one `step`)."""

    def __init__(self, cfg: VerifyConfig = VerifyConfig()) -> None:
        self.cfg = cfg
        self.store = ScanStore(cfg)
        self._last_seq: int | None = None
        self._node_submap: dict[int, int] = {}
        self._cur_profile: np.ndarray | None = None
        self._cur_travel_m = 0.0  # odometric travel of the frame being verified
        self._cur_pose = np.zeros(3)  # its dead-reckoned pose (x_m, y_m, theta_rad)
        self._matched_index = -1
        self._prev: Anchor | None = None  # the last confident match, propagated (hiermap.verify.propagate)
        self._n_steps = 0
        self._reg_conf = 0.0  # verified confidence of this frame's match before the box factor
        self._plain_conf = 0.0  # the same without the drift model's factors (then × the box factor)
        self._cur_chain = np.zeros(3)  # the current frame's local-chain pose (hiermap.verify.context)
        self._max_travel_m = 0.0  # stored frames beyond this travel are inside the exclusion window
        self.drift: DriftHypotheses | None = None  # heading-drift model (hiermap.verify.drift)
        self._codom: CorrectedOdometry | None = None  # drift-corrected dead reckoning (hiermap.verify.passes)
        if cfg.drift_tracking:
            self._codom = CorrectedOdometry()
            self.drift = DriftHypotheses(
                cfg.drift_hypotheses, knot_m=cfg.drift_knot_m,
                rate_prior_rad_per_m=cfg.drift_rate_prior_rad_per_m,
                drift_walk_rad_per_sqrt_m=cfg.drift_walk_rad_per_sqrt_m, rate_walk=cfg.drift_rate_walk,
                meas_std_rad=cfg.drift_meas_std_rad, max_std_rad=cfg.drift_max_std_rad,
                gate_max_rad=cfg.drift_gate_rad)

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
        self._cur_profile = prof
        ver = Verification(seq=int(frame.seq))
        max_travel_m = label.travelled_m - cfg.exclusion_m
        claim = bool(belief.relocalized and belief.node_id >= 0)
        odom = np.asarray(label.odom_pose, np.float64)
        self._cur_pose, self._cur_travel_m = odom, float(label.travelled_m)
        self._max_travel_m = max_travel_m
        self._cur_chain = chain_pose(self.store, pts, odom, cfg)
        self._reg_conf = self._plain_conf = 0.0
        if claim or cfg.global_frames > 0 or self._prev is not None:
            ver = self._verify(belief, claim, max_travel_m, desc, pts)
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
            n_before = self.drift.n_measurements
            self.drift.add(self._cur_travel_m, self.store.travelled_m[j], m)
            if self._codom is not None and (self.drift.split or self.drift.n_measurements != n_before):
                self._codom.refresh(self.drift)
        if self._codom is not None:
            self._codom.append(odom, float(label.travelled_m), self.drift)
        self.store.add(frame.seq, label.node_id, label.travelled_m, desc, pts, prof, float(odom[2]),
                       (float(odom[0]), float(odom[1])), self._cur_chain)
        self._node_submap.setdefault(int(label.node_id), int(label.submap_id))
        return ver

    # -- internals -------------------------------------------------------------------------------------
    def _candidates(self, belief: Belief) -> list[tuple[int, float]]:
        """(node id, filter posterior) of the nodes to verify, the MAP node first."""
        out = [(int(belief.node_id), float(belief.prob))]
        if self.cfg.candidates == "topk":
            for np_ in belief.topk[: self.cfg.top_k]:
                if np_.node_id != belief.node_id and np_.node_id >= 0:
                    out.append((int(np_.node_id), float(np_.prob)))
        return out

    def _filter_candidates(self, belief: Belief, max_travel_m: float, desc: np.ndarray
                           ) -> tuple[list[int], list[tuple[int, float]]]:
        """Stored indices of the filter's claim and (node, filter posterior) of each."""
        cfg = self.cfg
        idx: list[int] = []
        owner: list[tuple[int, float]] = []
        if cfg.candidates == "neighbours":  # the MAP node and the nodes before and after it
            nb = [belief.node_id, belief.node_id - 1, belief.node_id + 1]
            for i in self.store.nearest_of_node(nb, desc, max_travel_m, cfg.frames_per_node):
                idx.append(i)
                owner.append((self.store.node_of(i), float(belief.prob)))
        else:
            for node, prob in self._candidates(belief):
                for i in self.store.nearest_of_node(node, desc, max_travel_m, cfg.frames_per_node):
                    idx.append(i)
                    owner.append((node, prob))
        return idx, owner

    def _global_candidates(self, belief: Belief, max_travel_m: float, desc: np.ndarray, taken: list[int]
                           ) -> tuple[list[int], list[tuple[int, float]]]:
        """The `global_frames` stored frames nearest in appearance anywhere (not already in `taken`),
        with (node, prior): the filter's posterior of that node (MAP or top-k; 0 if absent) floored at
        `global_prior` ("max"), or `global_prior` ("fixed")."""
        cfg = self.cfg
        post = _posteriors(belief)
        seen = set(taken)
        idx: list[int] = []
        owner: list[tuple[int, float]] = []
        for i in self.store.nearest_global(desc, max_travel_m, cfg.global_frames):
            if i in seen:
                continue
            node = self.store.node_of(i)
            prior = cfg.global_prior if cfg.global_confidence == "fixed" else max(post.get(node, 0.0),
                                                                                  cfg.global_prior)
            idx.append(i)
            owner.append((node, prior))
        return idx, owner

    def _verify(self, belief: Belief, claim: bool, max_travel_m: float, desc: np.ndarray, pts: np.ndarray
                ) -> Verification:
        cfg = self.cfg
        src = pts
        if len(src) > cfg.max_source_points:
            src = src[np.round(np.linspace(0.0, len(src) - 1, cfg.max_source_points)).astype(np.int64)]
        idx, owner = self._filter_candidates(belief, max_travel_m, desc) if claim else ([], [])
        if cfg.global_confidence == "max":
            owner = [(n, max(p, cfg.global_prior) if cfg.global_frames > 0 else p) for n, p in owner]
        init: dict[int, np.ndarray] = {}  # candidate position -> predicted pose (ICP start)
        prop: set[int] = set()  # candidate positions of the propagated frames
        if self._prev is not None:
            pi, po, pp = propagated_candidates(self.store, self._prev, self._cur_pose, _posteriors(belief),
                                               cfg, max_travel_m, idx)
            prop = set(range(len(idx), len(idx) + len(pi)))
            if cfg.propagate_init:
                init = {len(idx) + k: p for k, p in enumerate(pp)}
            idx, owner = idx + pi, owner + po
        if cfg.global_frames > 0:
            gi, go = self._global_candidates(belief, max_travel_m, desc, idx)
            idx, owner = idx + gi, owner + go
        starts = None
        if (cfg.init_heading != "zero" or (cfg.heading_check and cfg.heading_prune_rad > 0)) and idx:
            travel_m, heading = self._cur_travel_m, float(self._cur_pose[2])
            rel = np.array([heading - self.store.odom_heading_of(i) for i in idx])
            starts = initial_rotations(rel, cfg)
            if cfg.heading_check and cfg.heading_prune_rad > 0:
                e = np.abs(wrap_angle(rel[:, None] - starts))
                gone = np.maximum(0.0, travel_m - np.array([self.store.travelled_m[i] for i in idx]))
                d = cfg.heading_tol_rad + cfg.heading_drift_rad_per_m * gone
                starts = np.where(e - d[:, None] > cfg.heading_prune_rad, np.nan, starts)
        init_xy = None
        if init and idx:
            starts, init_xy = predicted_starts(starts, init, len(idx), cfg)
        regs = register_top(src, [self.store.points_of(i) for i in idx], cfg,
                            [self.store.normals_of(i) for i in idx], cfg.refine_top, starts,
                            init_xy, sorted(prop) if cfg.propagate_refine else ()) if idx else []
        reg, conf = self._pick(regs, idx, owner, pts, belief)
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
            w, odom_w = self.store.odom_window(i, cfg.nearest_chain_m, max_travel_m)
            reg_pose = self._fused_heading(i, reg.pose) if cfg.drift_box_reg_std_rad > 0 else reg.pose
            i2, pose, ratio = nearest_in_chain(w, odom_w, i, self.store.odom_of(i), reg_pose,
                                               cfg.nearest_radius_m, cfg.nearest_heading_rad)
            if i2 != i:
                i = i2
                node = self.store.node_of(i)
            if cfg.nearest_box_decay > 0:
                box = float(np.exp(-(max(0.0, ratio - 1.0) / cfg.nearest_box_decay) ** 2))
                conf *= box
                self._plain_conf *= box
        self._matched_index = i
        submap = (int(belief.submap_id) if claim and node == belief.node_id
                  else self._node_submap.get(node, NO_NODE))
        return Verification(seq=int(belief.seq), node_id=node, submap_id=submap,
                            matched_seq=self.store.seqs[i], T_matched_scan=pose,
                            inlier_ratio=reg.inlier_ratio, rms_m=reg.rms_m,
                            score=reg.score, confidence=float(conf))

    def _heading_factor(self, i: int, theta_rad: float) -> tuple[float, float]:
        """exp(−(max(0, e − d) / heading_decay_rad)²): e = |wrap(odometric heading change from stored
        frame i to the current frame − the registration's rotation)|, d = heading_tol_rad +
        heading_drift_rad_per_m × the odometric travel between them; with drift tracking, where the
        drift model's d' = drift_tol_rad + drift_sigmas × its predicted std is smaller than d, e is
        taken against the drift-corrected heading change (minus the predicted drift) and d = d'.
        Returns (that factor, the factor without drift tracking)."""
        cfg = self.cfg
        travel_m, heading = self._cur_travel_m, float(self._cur_pose[2])
        m = float(wrap_angle(heading - self.store.odom_heading_of(i) - theta_rad))
        e = abs(m)
        d = cfg.heading_tol_rad + cfg.heading_drift_rad_per_m * max(0.0, travel_m - self.store.travelled_m[i])
        raw = float(np.exp(-(max(0.0, e - d) / cfg.heading_decay_rad) ** 2))
        if self.drift is not None:
            mean, std = self.drift.predict(travel_m, np.array([self.store.travelled_m[i]]))
            d2 = cfg.drift_tol_rad + cfg.drift_sigmas * float(std[0])
            if d2 < d:
                e2 = abs(float(wrap_angle(m - float(mean[0]))))
                return float(np.exp(-(max(0.0, e2 - d2) / cfg.heading_decay_rad) ** 2)), raw
        return raw, raw

    def _fused_heading(self, i: int, pose: np.ndarray) -> np.ndarray:
        """pose (3,) with its rotation replaced by the inverse-variance mean of the registration's
        (std drift_box_reg_std_rad) and the drift-corrected odometric heading change from stored frame
        i (std: the drift model's prediction), when the drift model is informative."""
        if self.drift is None or self._codom is None or not len(self._codom):
            return pose
        _, std = self.drift.predict(self._cur_travel_m, np.array([self.store.travelled_m[i]]))
        sd = float(std[0])
        if sd >= self.cfg.drift_max_std_rad:
            return pose
        odo = float(self._codom.relative_pose(i, self._cur_pose, self._cur_travel_m, self.drift)[2])
        r = self.cfg.drift_box_reg_std_rad
        w = r * r / (r * r + sd * sd)  # weight of the odometric heading
        out = np.array(pose, np.float64)
        out[2] = float(wrap_angle(pose[2] + w * float(wrap_angle(odo - pose[2]))))
        return out

    def _position_factor(self, i: int, pose: np.ndarray) -> float:
        """exp(−(max(0, e − d) / drift_pos_decay_m)²): e = distance between the registration's
        translation and the drift-corrected dead-reckoned position of the current frame in stored frame
        i (`hiermap.verify.passes`), d = drift_pos_tol_m + (drift_pos_per_m + drift_pos_lever × the
        predicted drift std) × the odometric travel between the two frames."""
        cfg = self.cfg
        assert self.drift is not None and self._codom is not None
        gone = max(0.0, self._cur_travel_m - self.store.travelled_m[i])
        _, std = self.drift.predict(self._cur_travel_m, np.array([self.store.travelled_m[i]]))
        pred = self._codom.relative_pose(i, self._cur_pose, self._cur_travel_m, self.drift)
        e = float(np.hypot(pred[0] - pose[0], pred[1] - pose[1]))
        d = cfg.drift_pos_tol_m + (cfg.drift_pos_per_m + cfg.drift_pos_lever * float(std[0])) * gone
        return float(np.exp(-(max(0.0, e - d) / cfg.drift_pos_decay_m) ** 2))

    def _pick(self, regs: list[Registration], idx: list[int], owner: list[tuple[int, float]],
              pts: np.ndarray, belief: Belief) -> tuple[Registration | None, float]:
        """The registration with the highest verified confidence (first wins ties), its score times the
        free-space, heading and context factors when on, and that confidence. The context check
        (`context.context_check`, factor <= 1) runs lazily, best confidence first, and only on the
        registrations that could still win: the same pick as checking all of them."""
        cfg = self.cfg
        cur_er = erode(self._cur_profile) if self._cur_profile is not None else None
        scored: list[tuple[float, float, float]] = []  # (score, plain score, prior) before the context factor
        for reg in regs:
            i = idx[reg.index]
            score = reg.score if cur_er is None else freespace_scored(
                reg.score, pts, cur_er, self.store.points_of(i), self.store.profile_of(i), reg.pose,
                cfg.freespace_margin_m, cfg.freespace_power)
            plain = score  # without the drift model's factors (what the drift model is offered)
            if cfg.heading_check and score > 0:
                f_used, f_raw = self._heading_factor(idx[reg.index], float(reg.pose[2]))
                score, plain = score * f_used, score * f_raw
            if self._codom is not None and cfg.drift_position_check and score > 0 and len(self._codom):
                score *= self._position_factor(idx[reg.index], reg.pose)
            prior = 1.0
            if cfg.confidence == "score_x_prob":
                prior = owner[reg.index][1]
            elif cfg.confidence == "score_x_conf":
                prior = float(belief.confidence)
            scored.append((score, plain, prior))
        confs = [score * prior for score, _, prior in scored]  # verified confidence before the context factor
        best, best_k, best_conf = None, -1, -1.0
        for k in sorted(range(len(regs)), key=lambda k: -confs[k]):  # stable: first wins ties
            score, plain, prior = scored[k]
            conf = confs[k]
            if conf < best_conf or (conf == best_conf and k > best_k):
                continue  # cannot win: the context factor only lowers it
            f = 1.0
            if cfg.context_check and conf > 0 and conf >= cfg.context_min_conf:
                f = context_check(self.store, idx[regs[k].index], regs[k].pose, pts, self._cur_chain,
                                  self._cur_travel_m, self._max_travel_m, cfg)[0]
            if conf * f > best_conf or (conf * f == best_conf and k < best_k):
                best, best_k, best_conf = replace(regs[k], score=float(score * f)), k, conf * f
                self._plain_conf = plain * prior * f
        return best, float(best_conf)


def _posteriors(belief: Belief) -> dict[int, float]:
    """The filter's posterior per node it lists (top-k, and the MAP node when relocalized)."""
    post = {int(t.node_id): float(t.prob) for t in belief.topk}
    if belief.relocalized and belief.node_id >= 0:
        post[int(belief.node_id)] = float(belief.prob)
    return post
