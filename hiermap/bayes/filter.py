"""Topological Bayesian inference over the map hierarchy (thesis §3.5, eq 3.24–3.36), log domain.

States: T^0 ("not in the mapped part", eq 3.2/3.5) and the mapped nodes, i.e. the nodes of completed
submaps in the eigen model whose end lies more than `exclusion_m` of travel behind the vehicle
(method.md §3 Decision: the last stretch is trivially similar, so it is no candidate). Per frame:

1. prediction (eq 3.30) at each of the vehicle's own node shifts with the banded node motion model in
   the signed forward displacement travelled since the previous one (eq 3.33–3.35, Erratum), and at
   submap shifts with the submap transition γ (eq 3.32, 3.36); T^0 ↔ mapped with rates per metre;
2. update: nodes carry no appearance (eq 3.29), so each node takes the observation likelihood of its
   submap (the marginalisation eq 3.25–3.27 with ν(T, S)), T^0 its own (`unmapped_model`; default
   "mixture": ½ the last modelled submap's + ½ a node kernel at `unmapped_tau` typical spreads, so a
   never-seen place cannot hand the posterior to whichever old node is slightly nearer — the issue #3
   saturation defect of "recent" alone); the evidence of a frame is weighted by its travel /
   `evidence_spacing_m` (consecutive scans are correlated; a standing vehicle adds no evidence), times
   `obs_weight`;
3. normalisation (log-sum-exp), MAP, top-k, confidence, hypothesis tracking (bayes.hypotheses).

The filter sees only Label + EigenFrame + EigenModel (the stage's wire inputs); its node table is
built from the labels.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hiermap.bayes.hypotheses import HypothesisParams, HypothesisTracker
from hiermap.bayes.motion import banded_node_prediction, submap_shift_prediction
from hiermap.bayes.ranking import rank_nodes
from hiermap.bayes.unmapped import calibrated_loglik, robust_floor, unmapped_loglik
from hiermap.observation import NearestExemplar, submap_loglik
from hiermap.segmentation import FrameRejected
from hiermap.types import NO_NODE, Belief, EigenFrame, EigenModel, Label, LoopEvent

TINY = 1e-300


class BayesConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    observation_model: str = Field("gaussian", pattern="^(gaussian|thesis)$")
    node_appearance: str = Field("exemplars", pattern="^(none|mean|exemplars)$",
                                 description="none: node = its submap's Gaussian (thesis eq 3.29); mean: "
                                 "the node's mean eigenframe; exemplars: its nearest exemplar frame")
    exemplar_var_scale: float = Field(0.5, gt=0, description="exemplar kernel variance / submap variance")
    obs_weight: float = Field(0.1, ge=0, description="tempering of the log-likelihood per frame")
    evidence_spacing_m: float = Field(1.0, gt=0, description="travel that counts as one full observation")
    var_floor: float = Field(1e-3, gt=0, description="floor on per-dimension variances")
    unmapped_offset: float = Field(0.0, description="added to the T^0 log-likelihood (before weighting)")
    unmapped_model: str = Field("mixture", pattern="^(recent|background|calibrated|mixture)$",
                                description="T^0 likelihood: recent = last mapped submap; background = "
                                "whole-map PCA density; calibrated = a node kernel at squared distance "
                                "unmapped_tau·(typical submap spread); mixture = ½ recent + ½ calibrated")
    loglik_ratio_cap: float = Field(0.0, ge=0, description="robust likelihood: no state's log-lik "
                                    "falls more than this below the frame's best (nats, unweighted); 0: off")
    unmapped_tau: float = Field(2.0, gt=0, description="calibrated T^0: distance, in typical submap spreads")
    thesis_unmapped_loglik: float = Field(-0.5, description="T^0 log-likelihood for the thesis model")
    exclusion_m: float = Field(20.0, ge=0, description="recent travel excluded from the candidates")
    motion_sigma_m: float = Field(3.0, gt=0, description="σ of the node motion model, metres")
    band_sigmas: float = Field(3.0, gt=0)
    gamma: float = Field(0.9, ge=0, le=1, description="γ: P(move to next submap | shift reported)")
    p_enter_per_m: float = Field(0.02, ge=0, le=1, description="T^0 → mapped, per metre")
    p_leave_per_m: float = Field(0.01, ge=0, le=1, description="mapped → T^0, per metre")
    top_k: int = Field(5, ge=1)
    relocalize_min_mass: float = Field(0.0, ge=0, le=1,
                                       description="name the best mapped node when its confidence >= this")
    open_threshold: float = Field(0.5, ge=0, le=1)
    hold_threshold: float = Field(0.3, ge=0, le=1)
    confirm_m: float = Field(10.0, ge=0)
    reject_m: float = Field(8.0, ge=0)
    consistency_nodes: int = Field(2, ge=0)
    support_scale_m: float = Field(20.0, ge=0, description="confidence × (1-exp(-support/scale)); 0: off")


class TopologicalFilter:
    """Posterior over T^0 and the mapped nodes (one object, one `step`)."""

    def __init__(self, cfg: BayesConfig = BayesConfig()) -> None:
        self.cfg = cfg
        self._last_seq: int | None = None
        self._node_submap: list[int] = []
        self._node_start: list[float] = []
        self._n_adm = 0  # admitted candidate prefix (only grows)
        self._cache_n = -1
        self._cache: tuple[np.ndarray, float, np.ndarray, np.ndarray] | None = None
        self._travel = 0.0
        self._last_node_shift_m = 0.0
        self._model: EigenModel | None = None
        self._logp = np.zeros(1)  # log posterior [T^0, mapped nodes 0..n-1]
        self._p = np.ones(1)  # the same, normalised probabilities
        self._ex_kernel: NearestExemplar | None = None  # per model
        self._rows_key: tuple[int, int] = (-1, -1)  # (model version, n) of the cached rows
        self._rows = np.zeros(0, np.int64)
        self._calib_key = -1  # model version of the cached calibrated T^0 log-likelihood
        self._calib = 0.0
        self._hyp = HypothesisTracker(HypothesisParams(cfg.open_threshold, cfg.hold_threshold, cfg.confirm_m,
                                                       cfg.reject_m, cfg.consistency_nodes))

    @property
    def n_candidates(self) -> int:
        return self._logp.shape[0] - 1

    def _check(self, label: Label, eig: EigenFrame, model: EigenModel | None) -> None:
        seq = int(label.seq)
        if self._last_seq is not None and seq <= self._last_seq:
            raise FrameRejected(seq, f"seq {seq} <= last accepted {self._last_seq} (duplicate/out of order)")
        if eig.seq != seq:
            raise FrameRejected(seq, f"eigenframe seq {eig.seq} does not match label seq {seq}")
        if label.node_id != len(self._node_submap) - 1 and label.node_id != len(self._node_submap):
            raise FrameRejected(seq, f"label.node_id={label.node_id} after node {len(self._node_submap) - 1}")
        if model is not None and model.submap_means.shape[1:] != eig.w.shape:
            raise FrameRejected(seq, f"model λ={model.submap_means.shape[1:]} != eigenframe {eig.w.shape}")

    def step(self, label: Label, eig: EigenFrame,
             model: EigenModel | None) -> tuple[Belief, tuple[LoopEvent, ...]]:
        """One frame: predict, update, normalise; returns the belief and any loop events."""
        self._check(label, eig, model)
        cfg = self.cfg
        self._last_seq = int(label.seq)
        step_m = max(0.0, label.travelled_m - self._travel) if self._node_submap else 0.0
        self._travel = label.travelled_m
        if label.node_id == len(self._node_submap):
            self._node_submap.append(label.submap_id)
            self._node_start.append(label.travelled_m)
        if model is not None:
            self._model = model
            self._ex_kernel = None
            self._rows_key = (-1, -1)
        p = self._grow(self._p.copy())
        # ---- prediction ----
        n = p.shape[0] - 1
        if n > 0:
            centres, end_m, first_next, _ = self._tables(n)
            if label.node_shift:  # a submap shift is a node shift too
                delta = label.travelled_m - self._last_node_shift_m
                moved, left = banded_node_prediction(p[1:], centres, end_m, delta, cfg.motion_sigma_m,
                                                     cfg.band_sigmas)
                if label.submap_shift:  # γ: next mapped submap's first node; 1 − γ: node motion only
                    jumped, left_j = submap_shift_prediction(p[1:], first_next, 1.0)
                    moved = cfg.gamma * jumped + (1.0 - cfg.gamma) * moved
                    left = cfg.gamma * left_j + (1.0 - cfg.gamma) * left
                p[1:] = moved
                p[0] += left
            enter = min(1.0, cfg.p_enter_per_m * step_m) * p[0]
            leave = min(1.0, cfg.p_leave_per_m * step_m) * p[1:]
            p[0] += leave.sum() - enter
            p[1:] += enter / n - leave
        if label.node_shift:
            self._last_node_shift_m = label.travelled_m
        logp = np.log(np.maximum(p, TINY))
        # ---- update ----
        weight = cfg.obs_weight * min(1.0, step_m / cfg.evidence_spacing_m)
        m = self._model
        if n > 0 and weight > 0 and m is not None and eig.model_version == m.version:
            rows = self._model_rows(m, n)
            ll_last = submap_loglik(eig.w, m.submap_means[-1:], m.submap_spreads[-1:],
                                    cfg.observation_model, cfg.var_floor)[0]
            mode = cfg.node_appearance
            if mode == "mean" and m.node_means is not None and len(m.node_ids) >= n \
                    and int(m.node_ids[n - 1]) == n - 1:  # node rows are node ids 0..
                ll_nodes = submap_loglik(eig.w, m.node_means[:n], m.submap_spreads[rows],
                                         cfg.observation_model, cfg.var_floor)
            elif mode == "exemplars" and m.exemplar_nodes is not None:
                ll_nodes = self._exemplar_loglik(eig.w, m, n, rows)
            else:
                ll_sub = submap_loglik(eig.w, m.submap_means, m.submap_spreads, cfg.observation_model,
                                       cfg.var_floor)
                ll_nodes = ll_sub[rows]
            ll0 = self._unmapped_loglik(eig.w, m, float(ll_last)) + cfg.unmapped_offset
            if cfg.loglik_ratio_cap > 0:
                ll0, ll_nodes = robust_floor(ll0, ll_nodes, cfg.loglik_ratio_cap)
            logp[0] += weight * ll0
            logp[1:] += weight * ll_nodes
        top = float(np.max(logp))
        q = np.exp(logp - top)
        z = float(np.sum(q))
        self._logp = logp - (top + float(np.log(z)))
        self._p = q / z
        return self._belief(label, step_m, self._p)

    # -- internals -------------------------------------------------------------------------------------
    def _unmapped_loglik(self, w: np.ndarray, m: EigenModel, ll_recent: float) -> float:
        """log p(W_t | T^0) for `cfg.unmapped_model` (before the offset and the weight; bayes.unmapped)."""
        cfg = self.cfg
        if cfg.unmapped_model in ("calibrated", "mixture") and self._calib_key != m.version:
            scale = cfg.exemplar_var_scale if cfg.node_appearance == "exemplars" else 1.0
            self._calib = calibrated_loglik(m, w.shape[0], cfg.unmapped_tau, scale, cfg.observation_model,
                                            cfg.var_floor)
            self._calib_key = m.version
        return unmapped_loglik(cfg.unmapped_model, w, m, ll_recent, self._calib, cfg.observation_model,
                               cfg.var_floor, cfg.thesis_unmapped_loglik)

    def _model_rows(self, m: EigenModel, n: int) -> np.ndarray:
        """(n,) row of each mapped node's submap in the model (cached per model version and n)."""
        if self._rows_key != (m.version, n):
            self._rows = np.searchsorted(m.submap_ids, self._tables(n)[3])
            self._rows_key = (m.version, n)
        return self._rows

    def _exemplar_loglik(self, w: np.ndarray, m: EigenModel, n: int, rows: np.ndarray) -> np.ndarray:
        """(n,) per node: the likelihood of its nearest exemplar (its submap's spread); −inf if none."""
        cfg = self.cfg
        if self._ex_kernel is None:
            self._ex_kernel = NearestExemplar(m.exemplar_w, m.exemplar_nodes)
        if self._ex_kernel.n != n:  # the kernels' normalisers change only with the model and n
            self._ex_kernel.prepare(n, cfg.exemplar_var_scale * m.submap_spreads[rows], w.shape[0],
                                    cfg.observation_model, cfg.var_floor)
        return self._ex_kernel.loglik(w)

    def _grow(self, p: np.ndarray) -> np.ndarray:
        """Admit the next nodes once their submap is modelled and they lie `exclusion_m` behind (O(1))."""
        m = self._model
        if m is None or len(m.submap_ids) == 0:
            return p
        last_sub = int(m.submap_ids[-1])
        k, nn = self._n_adm, len(self._node_submap)
        limit = self._travel - self.cfg.exclusion_m
        while k + 1 < nn and self._node_submap[k] <= last_sub and self._node_start[k + 1] <= limit:
            k += 1
        if k > self._n_adm:
            p = np.concatenate([p, np.zeros(k - self._n_adm)])
            self._n_adm = k
        return p

    def _tables(self, n: int) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """(centres (n,), end of the mapped part, first node of each node's next submap (n,), rows)."""
        if self._cache_n != n or self._cache is None:
            starts = np.asarray(self._node_start[: n + 1])
            centres = 0.5 * (starts[:n] + starts[1: n + 1])
            subs = np.asarray(self._node_submap[:n], np.int64)
            first = np.full(n, -1, np.int64)
            change = np.flatnonzero(np.diff(subs) != 0) + 1
            if change.size:
                k = np.searchsorted(change, np.arange(n), side="right")
                has = k < change.size
                first[has] = change[k[has]]
            self._cache = (centres, float(starts[n]), first, subs)
            self._cache_n = n
        return self._cache

    def _belief(self, label: Label, step_m: float, p: np.ndarray) -> tuple[Belief, tuple[LoopEvent, ...]]:
        """Belief from the normalised posterior p = [T^0, nodes]."""
        cfg = self.cfg
        n = p.shape[0] - 1
        best, conf, topk = NO_NODE, 0.0, ()
        best_sub = NO_NODE
        if n > 0:
            best, topk, conf = rank_nodes(p, cfg.top_k)
            best_sub = self._node_submap[best]
        relocalized = n > 0 and conf >= cfg.relocalize_min_mass
        state, hnode, events = self._hyp.step(int(label.seq), label.node_id, best, best_sub, conf, step_m)
        if cfg.support_scale_m > 0:
            support = self._hyp.support_m if state in ("open", "confirmed") else 0.0
            conf *= 1.0 - float(np.exp(-(support + step_m) / cfg.support_scale_m))
        if relocalized:
            node_id, sub_id, prob = best, best_sub, float(p[1 + best])
        else:
            node_id, sub_id, prob = label.node_id, label.submap_id, float(p[0])
        belief = Belief(seq=int(label.seq), node_id=node_id, submap_id=sub_id, prob=prob,
                        p_unmapped=float(p[0]),
                        relocalized=bool(relocalized), topk=topk, hypothesis=state, hypothesis_node=hnode,
                        confidence=conf)
        return belief, events
