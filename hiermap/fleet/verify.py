"""Geometric verification of cross-vehicle claims against the PEER's stored scans (not in the thesis).

The cross-vehicle filter (`hiermap.fleet.localizer`, §3.5 over a foreign map) names a peer node from
appearance alone; on a partial peer map (live timing) its best node wins too often. As a vehicle's
own filter does (`hiermap.verify`, docs/method-impl.md §5), the claim is checked by scan
registration — here against the scans the PEER recorded:

1. **store**: every peer frame once its peer label arrived (frames and labels may arrive in any
   order; they are paired by seq), under the label's node, exactly as `hiermap.verify` stores a
   vehicle's own frames (`store.points`, `store.descriptor`, `ScanStore`);
2. **candidates**: when the cross belief is relocalized, the `frames_per_node` peer frames nearest
   in appearance among the named peer node and its two chain neighbours (`candidates="neighbours"`)
   or per node of the MAP node / the belief's top-k (`"map"`, `"topk"`); on every frame (global
   search, `global_frames` G) also the G peer frames nearest in appearance anywhere. No exclusion
   window: the peer's map is not this vehicle's own recent past (`exclusion_m` is not used);
3. **registration**: the own scan against all candidates in one ICP batch
   (`hiermap.verify.register.register_top`: the best, or the `refine_top` best distinct frames); with
   `freespace_power` > 0 each score is also multiplied by the free-space consistency of the two
   scans (`hiermap.verify.freespace`, profiles stored with the peer's scans); the registration with
   the highest confidence names the verified peer node — the switches of a vehicle's own verifier;
4. **confidence**: score, or score × the prior of the named node (the cross posterior, floored at
   `global_prior` with the global search, `global_confidence`), or × the filter's confidence.

`CrossVerifier.step(frame, belief) -> Verification` (node ids are the peer's). Deterministic: the
same peer frames/labels and own frames in the same order give the same output.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hiermap.errors import InputError
from hiermap.types import NO_NODE, Belief, Frame, Label, Verification
from hiermap.verify.config import VerifyConfig
from hiermap.verify.freespace import erode, freespace_scored, polar_profile
from hiermap.verify.register import Registration, register_top
from hiermap.verify.store import ScanStore, descriptor, points

NO_EXCLUSION_M = np.inf  # every stored peer frame is a candidate


class CrossVerifier:
    """The peer's scans per peer node, and the verification of own frames against them."""

    def __init__(self, cfg: VerifyConfig = VerifyConfig()) -> None:
        self.cfg = cfg
        self.store = ScanStore(cfg)
        self._stored: set[int] = set()
        self._frames: dict[int, tuple] = {}  # seq -> (desc, pts, profile) awaiting a label
        self._labels: dict[int, Label] = {}  # seq -> label awaiting its frame
        self._node_submap: dict[int, int] = {}

    # ---- the peer's scans ------------------------------------------------------------------------
    def add_peer_frame(self, frame: Frame) -> bool:
        """One peer frame (any order); stored once its label is there. False: already seen."""
        seq = int(frame.seq)
        if seq in self._stored or seq in self._frames:
            return False
        if np.asarray(frame.ranges_m).ndim != 1:
            raise InputError(f"peer frame seq={seq}: ranges_m must be 1-D, got shape "
                             f"{np.asarray(frame.ranges_m).shape}")
        cfg = self.cfg
        item = (descriptor(frame, cfg.descriptor_size, cfg.descriptor_clip_m),
                points(frame, cfg.max_stored_points, cfg.max_point_range_m), self._profile(frame))
        label = self._labels.pop(seq, None)
        if label is None:
            self._frames[seq] = item
        else:
            self._store(label, *item)
        return True

    def add_peer_label(self, label: Label) -> bool:
        """One peer label (any order); its frame is stored once both are there. False: already seen."""
        seq = int(label.seq)
        if seq in self._stored or seq in self._labels:
            return False
        if label.node_id < 0:
            raise InputError(f"peer label seq={seq}: node_id={label.node_id}; every labelled frame "
                             "belongs to a node")
        item = self._frames.pop(seq, None)
        if item is None:
            self._labels[seq] = label
        else:
            self._store(label, *item)
        return True

    def _profile(self, frame: Frame) -> np.ndarray | None:
        cfg = self.cfg
        if cfg.freespace_power <= 0:
            return None
        return polar_profile(frame, cfg.freespace_bins, cfg.freespace_no_return_m)

    def _store(self, label: Label, desc: np.ndarray, pts: np.ndarray, profile: np.ndarray | None) -> None:
        self.store.add(int(label.seq), int(label.node_id), float(label.travelled_m), desc, pts, profile)
        self._stored.add(int(label.seq))
        self._node_submap.setdefault(int(label.node_id), int(label.submap_id))

    @property
    def n_stored(self) -> int:
        return len(self.store)

    # ---- one own frame -----------------------------------------------------------------------------
    def step(self, frame: Frame, belief: Belief) -> Verification:
        """Verify the cross `belief` (peer node ids) at the own `frame` against the stored peer scans."""
        cfg = self.cfg
        seq = int(frame.seq)
        claim = bool(belief.relocalized and belief.node_id >= 0)
        if len(self.store) == 0 or not (claim or cfg.global_frames > 0):
            return Verification(seq=seq)
        desc = descriptor(frame, cfg.descriptor_size, cfg.descriptor_clip_m)
        src = points(frame, cfg.max_stored_points, cfg.max_point_range_m)
        if len(src) > cfg.max_source_points:
            src = src[np.round(np.linspace(0.0, len(src) - 1, cfg.max_source_points)).astype(np.int64)]
        idx, prior = self._claim_candidates(belief, desc) if claim else ([], [])
        if cfg.global_frames > 0:
            post = {int(t.node_id): float(t.prob) for t in belief.topk}
            if claim:
                post[int(belief.node_id)] = float(belief.prob)
                if cfg.global_confidence == "max":
                    prior = [max(p, cfg.global_prior) for p in prior]
            seen = set(idx)
            for i in self.store.nearest_global(desc, NO_EXCLUSION_M, cfg.global_frames):
                if i in seen:
                    continue
                node = self.store.node_of(i)
                idx.append(i)
                prior.append(cfg.global_prior if cfg.global_confidence == "fixed"
                             else max(post.get(node, 0.0), cfg.global_prior))
        regs = register_top(src, [self.store.points_of(i) for i in idx], cfg,
                            [self.store.normals_of(i) for i in idx], cfg.refine_top) if idx else []
        reg, conf = self._pick(regs, idx, prior, frame, belief)
        if reg is None:
            return Verification(seq=seq)
        i = idx[reg.index]
        node = self.store.node_of(i)
        return Verification(seq=seq, node_id=node, submap_id=self._node_submap.get(node, NO_NODE),
                            matched_seq=self.store.seqs[i], T_matched_scan=reg.pose,
                            inlier_ratio=reg.inlier_ratio, rms_m=reg.rms_m, score=reg.score,
                            confidence=float(conf))

    def _pick(self, regs: list[Registration], idx: list[int], prior: list[float], frame: Frame,
              belief: Belief) -> tuple[Registration | None, float]:
        """The registration of highest confidence (first wins ties), its score × the free-space factor
        when on, and that confidence (as `hiermap.verify.Verifier` picks)."""
        cfg = self.cfg
        cur = self._profile(frame)
        cur_er = erode(cur) if cur is not None else None
        pts = points(frame, cfg.max_stored_points, cfg.max_point_range_m) if cur_er is not None else None
        best: Registration | None = None
        best_conf = -1.0
        for reg in regs:
            i = idx[reg.index]
            score = reg.score if cur_er is None else freespace_scored(
                reg.score, pts, cur_er, self.store.points_of(i), self.store.profile_of(i), reg.pose,
                cfg.freespace_margin_m, cfg.freespace_power)
            conf = score
            if cfg.confidence == "score_x_prob":
                conf *= prior[reg.index]
            elif cfg.confidence == "score_x_conf":
                conf *= float(belief.confidence)
            if conf > best_conf:
                best, best_conf = replace(reg, score=float(score)), conf
        return best, float(best_conf)

    def _claim_candidates(self, belief: Belief, desc: np.ndarray) -> tuple[list[int], list[float]]:
        """Stored peer frames of the filter's claim and the cross posterior of each one's claim."""
        cfg, store = self.cfg, self.store
        if cfg.candidates == "neighbours":
            nb = [belief.node_id, belief.node_id - 1, belief.node_id + 1]
            idx = store.nearest_of_node(nb, desc, NO_EXCLUSION_M, cfg.frames_per_node)
            return idx, [float(belief.prob)] * len(idx)
        nodes = [(int(belief.node_id), float(belief.prob))]
        if cfg.candidates == "topk":
            nodes += [(int(t.node_id), float(t.prob)) for t in belief.topk[: cfg.top_k]
                      if t.node_id != belief.node_id and t.node_id >= 0]
        idx, prior = [], []
        for node, prob in nodes:
            got = store.nearest_of_node(node, desc, NO_EXCLUSION_M, cfg.frames_per_node)
            idx += got
            prior += [prob] * len(got)
        return idx, prior
