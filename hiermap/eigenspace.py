"""Incremental eigenspace appearance model (thesis §3.4, eq 3.10–3.21; rebuild at submap shifts §3.6.7).

Decision (method.md §2): the thesis re-runs PCA over all stored frames. Here running sums are kept,
all on frames shifted by a fixed reference scan `K` (the first frame) for numerical conditioning:

* global: n, Σs', Σs's'ᵀ over every frame of the completed submaps (upper triangle, BLAS `dsyr`);
* per completed submap i: f_i, mean s̄_i and the centred scatter M_i = Σ_j (s_ij − s̄_i)(s_ij − s̄_i)ᵀ
  (packed upper triangle, float32).

A rebuild is then one d×d symmetric eigendecomposition of C = Σs's'ᵀ/n − m'm'ᵀ, independent of the
number of frames. In the new basis U (d×λ), the submap Gaussians need no re-projection:

* W̄^i = Uᵀ(s̄_i − Ψ)                                           (eq 3.20)
* σ^i = 1/(f_i−1) Σ_j ‖Uᵀ(s_ij − s̄_i)‖² = tr(Uᵀ M_i U)/(f_i−1) = ⟨M_i, UUᵀ⟩_F/(f_i−1)   (eq 3.21)

the Frobenius product computed for all submaps as one (n_submaps × d(d+1)/2) mat-vec. Per node only
f and Σs are kept, giving node means Uᵀ(s̄_node − Ψ), plus one raw exemplar frame per
`exemplar_spacing_m` of travel, projected at each rebuild (cost grows with travel, not frames). Frames
are projected with the current basis, W = Uᵀ(s − Ψ) (eq 3.12–3.13).

Rebuild timing (docs/method-impl.md): a frame is projected before its label is absorbed, so the
label that starts submap i+1 closes submap i and rebuilds the model, and the model is delivered with
(and first used by) the next frame. The projection thus needs no label, and the eigenspace stage
runs it beside segmentation instead of after it.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg.blas import dsyr

from hiermap.alignment import AlignmentConfig, ViewpointAligner
from hiermap.eigen_linalg import SymPacking, leading_basis, put_row
from hiermap.segmentation import FrameRejected, check_frame
from hiermap.types import EigenFrame, EigenModel, Frame, Label
from hiermap.wavelet import clean_ranges


class EigenspaceConfig(BaseModel):
    """λ and the scan preprocessing of the appearance model."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    n_components: int = Field(40, ge=1, description="λ, leading eigenvectors kept (thesis: 20–80)")
    clip_range_m: float | None = Field(20.0, gt=0, description="clip ranges before PCA (None: max range)")
    exemplar_spacing_m: float | None = Field(2.0, gt=0, description="keep one raw frame per this much "
                                             "travel as a node exemplar (None: no exemplars)")
    feature: str = Field("sorted", pattern="^(ranges|sorted)$",
                         description="ranges: the scan as is (thesis); sorted: ranges in increasing order")


class Eigenspace:
    """Projects frames into the map space and rebuilds it at submap shifts (one object, one `step`:
    `project` then `absorb`, which the eigenspace stage runs apart)."""

    def __init__(self, cfg: EigenspaceConfig = EigenspaceConfig(),
                 alignment: AlignmentConfig = AlignmentConfig()) -> None:
        self.cfg = cfg
        self.aligner = ViewpointAligner(alignment) if alignment.enabled else None
        self._last_seq: int | None = None
        self._d: int | None = None
        self._K: np.ndarray | None = None
        self._n = 0
        self._S1: np.ndarray | None = None
        self._S2: np.ndarray | None = None  # upper triangle, Fortran order for dsyr
        self._cur_id = -1
        self._cur_n = 0
        self._cur_S1: np.ndarray | None = None
        self._cur_S2: np.ndarray | None = None
        self._ids: list[int] = []
        self._counts: list[int] = []
        self._means: list[np.ndarray] = []
        self._scatter = np.zeros((0, 0), np.float32)  # (capacity, d(d+1)/2) packed M_i
        self._packing: SymPacking | None = None
        self._node_id = -1
        self._node_n = 0
        self._ex_nodes: list[int] = []
        self._ex = np.zeros((0, 0), np.float32)  # (capacity, d) raw exemplar frames
        self._ex_last_m = -np.inf
        self._node_S1: np.ndarray | None = None
        self._node_ids: list[int] = []
        self._node_counts: list[int] = []
        self._node_means = np.zeros((0, 0))  # (capacity, d) mean raw frame of each completed node
        self._version = 0
        self._mean = np.zeros(0)
        self._U = np.zeros((0, 0))
        self._pending: EigenModel | None = None  # rebuilt, not yet delivered by `project`
        # (frame, s, aligner after the frame) of the last frame `_appearance` saw
        self._cache: tuple[Frame, np.ndarray, ViewpointAligner | None] | None = None

    @property
    def n_frames(self) -> int:
        return self._n + self._cur_n

    def preprocess(self, frame: Frame) -> np.ndarray:
        """(d,) float64 appearance vector s of a frame: cleaned (and optionally aligned, clipped) ranges."""
        return self._preprocess_with(frame, self.aligner)

    def _preprocess_with(self, frame: Frame, aligner: ViewpointAligner | None) -> np.ndarray:
        z, _ = clean_ranges(frame.ranges_m, frame.max_range_m)
        if aligner is not None:
            z = aligner.align(z, frame)
        if self.cfg.clip_range_m is not None:
            z = np.minimum(z, self.cfg.clip_range_m)
        if self.cfg.feature == "sorted":
            z = np.sort(z)
        return z

    def step(self, frame: Frame, label: Label) -> tuple[EigenFrame, EigenModel | None]:
        """`project` then `absorb`: the eigenframe of `frame` (and the model it is projected in, when no
        frame used that model before), then `frame` added to `label`'s submap and node."""
        out = self.project(frame)
        self.absorb(frame, label)
        return out

    def project(self, frame: Frame) -> tuple[EigenFrame, EigenModel | None]:
        """W = Uᵀ(s − Ψ) (eq 3.12–3.13) in the current model, and that model when it is new: a rebuild
        triggered by an earlier label is delivered with the first frame projected in it (its `seq`).

        Needs no label, so the eigenspace stage publishes it while segmentation labels the same frame
        (docs/method-impl.md, "Rebuild timing"). Raises FrameRejected on a bad frame; changes no state
        but a cache of `frame`'s appearance vector for `absorb`.
        """
        check_frame(frame, self._last_seq, self._d)
        s = self._appearance(frame)
        pending = self._pending
        model = dataclasses.replace(pending, seq=int(frame.seq)) if pending is not None else None
        lam = self.cfg.n_components
        w = self._U.T @ (s - self._mean) if self._version > 0 else np.zeros(lam)
        return EigenFrame(seq=int(frame.seq), model_version=self._version, w=w), model

    def absorb(self, frame: Frame, label: Label) -> None:
        """Add `frame` to `label`'s node and submap (running sums). A submap shift first closes the
        previous submap and rebuilds the model (§3.6.7), which the next `project` delivers.
        Raises FrameRejected (no state changed) on a bad frame or a label that does not follow."""
        if not self._cached(frame):  # `project` checked this very frame, and no state changed since
            check_frame(frame, self._last_seq, self._d)
        if label.seq != frame.seq:
            raise FrameRejected(frame.seq, f"label.seq={label.seq} does not match frame.seq={frame.seq}")
        if self._cur_id >= 0 and label.submap_id not in (self._cur_id, self._cur_id + 1):
            raise FrameRejected(frame.seq, f"label.submap_id={label.submap_id} after {self._cur_id}")
        s = self._appearance(frame)
        if self.aligner is not None:
            self.aligner = self._cache[2]  # the aligner state after this frame (`_appearance`)
        self._cache = None
        self._last_seq = int(frame.seq)
        self._pending = None  # delivered by `project`, or never used (the stream went on without it)
        if self._d is None:
            self._init(s)
        if label.node_id != self._node_id:
            if self._node_n > 0:
                self._node_ids.append(self._node_id)
                self._node_counts.append(self._node_n)
                self._node_means = put_row(self._node_means, len(self._node_ids) - 1,
                                            self._node_S1 / self._node_n + self._K)
            self._node_id, self._node_n, self._node_S1 = label.node_id, 0, np.zeros(self._d)
        if label.submap_id != self._cur_id:
            if self._cur_id >= 0 and self._cur_n > 0:
                self._close_submap()
                self._pending = self._rebuild(int(frame.seq))
            self._cur_id, self._cur_n = label.submap_id, 0
            self._cur_S1 = np.zeros(self._d)
            self._cur_S2 = np.zeros((self._d, self._d), order="F")
        self._keep_exemplar(s, label)
        sp = s - self._K
        self._node_n += 1
        self._node_S1 += sp
        self._cur_n += 1
        self._cur_S1 += sp
        dsyr(1.0, sp, a=self._cur_S2, overwrite_a=True)

    # -- internals -------------------------------------------------------------------------------------
    def _cached(self, frame: Frame) -> bool:
        c = self._cache
        return c is not None and c[0] is frame  # the very frame object

    def _appearance(self, frame: Frame) -> np.ndarray:
        """`preprocess(frame)` once per frame: `project` and `absorb` of one frame share it. With the
        viewpoint aligner (stateful: running references) the aligner runs on a copy, which `absorb`
        keeps, so a frame projected but never absorbed leaves no trace."""
        if self._cached(frame):
            return self._cache[1]
        aligner = copy.deepcopy(self.aligner) if self.aligner is not None else None
        s = self._preprocess_with(frame, aligner)
        self._cache = (frame, s, aligner)
        return s

    def _init(self, s: np.ndarray) -> None:
        d = s.shape[0]
        self._d, self._K = d, s.copy()
        self._S1, self._S2 = np.zeros(d), np.zeros((d, d), order="F")
        self._packing = SymPacking(d)  # the scatter rows' layout
        self._scatter = np.zeros((8, self._packing.size), np.float32)
        self._ex = np.zeros((64, d), np.float32)
        self._node_means = np.zeros((64, d))

    def _keep_exemplar(self, s: np.ndarray, label: Label) -> None:
        spacing = self.cfg.exemplar_spacing_m
        if spacing is None:
            return
        new_node = not self._ex_nodes or self._ex_nodes[-1] != label.node_id
        if not (new_node or label.travelled_m - self._ex_last_m >= spacing):
            return
        self._ex = put_row(self._ex, len(self._ex_nodes), s)
        self._ex_nodes.append(label.node_id)
        self._ex_last_m = label.travelled_m

    def _close_submap(self) -> None:
        f, S1, S2 = self._cur_n, self._cur_S1, self._cur_S2
        m = S1 / f
        packed = self._packing.pack_centred(S2, f, m)  # M_i = S2 − f·m mᵀ, upper triangle only
        self._scatter = put_row(self._scatter, len(self._ids), packed)
        self._ids.append(self._cur_id)
        self._counts.append(f)
        self._means.append(m + self._K)
        self._n += f
        self._S1 += S1
        self._S2 += S2

    def _rebuild(self, seq: int) -> EigenModel:
        n = self._n
        m = self._S1 / n
        # C = Σs's'ᵀ/n − m'm'ᵀ, of which only the upper triangle is right (the sums keep no lower one).
        # LAPACK reads only the lower triangle of its argument (lower=True) and Cᵀ's lower triangle is
        # C's upper one, so Cᵀ is passed: no symmetrised copy, the same values as the full C. m'm'ᵀ is
        # symmetric, so its transpose keeps both operands of the subtraction in Fortran order.
        Cu = self._S2 / n
        Cu -= np.outer(m, m).T
        evals, U = leading_basis(Cu.T, self.cfg.n_components)
        self._mean, self._U = m + self._K, U
        self._version += 1
        k = len(self._ids)
        P2 = self._packing.frobenius_weights(U @ U.T)
        counts = np.asarray(self._counts, np.int64)
        tr = (self._scatter[:k] @ P2.astype(np.float32)).astype(np.float64) if k else np.zeros(0)
        spreads = np.where(counts > 1, np.maximum(tr, 0.0) / np.maximum(counts - 1, 1), 0.0)
        means = (np.asarray(self._means) - self._mean) @ U
        node_means = (self._node_means[: len(self._node_ids)] - self._mean) @ U
        k_ex = len(self._ex_nodes)
        ex_w = (self._ex[:k_ex] @ U.astype(np.float32)).astype(np.float64) - self._mean @ U if k_ex else None
        return EigenModel(version=self._version, seq=seq, mean=self._mean.copy(), basis=U.copy(),
                          submap_ids=np.asarray(self._ids, np.int64), submap_means=means,
                          submap_spreads=spreads, submap_counts=counts, eigenvalues=evals,
                          node_ids=np.asarray(self._node_ids, np.int64), node_means=node_means,
                          node_counts=np.asarray(self._node_counts, np.int64),
                          exemplar_nodes=np.asarray(self._ex_nodes, np.int64) if k_ex else None,
                          exemplar_w=ex_w)
