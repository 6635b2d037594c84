"""Single-scan nearest neighbour in the PCA eigenspace: what the Bayes filter adds over it.

Each frame is represented by its eigenframe `W = Uᵀ(s − Ψ)` (thesis eq 3.12–3.13). The evaluation
passes the eigenframes of *our* pipeline re-projected with its final eigen model (the same space the
filter uses, see `hiermap.eval.ours`); with no model at hand, `fit_eigenframes` fits a PCA with λ
components on all frames (clipped ranges), which if anything favours the peer (it sees the future).
At query t the candidate with the smallest Euclidean eigenframe distance is named; confidence = −d.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import Field

from hiermap.errors import InputError
from hiermap.peers.base import PeerConfig, PeerResult, Timer, candidate_counts, valid_mask
from hiermap.types import Frame


class EigenNNConfig(PeerConfig):
    n_components: int = Field(40, ge=1, description="λ of the fallback PCA")
    clip_range_m: float = Field(20.0, gt=0.0, description="fallback PCA: ranges clipped, no-returns set here")


def scan_matrix(frames: Sequence[Frame], clip_range_m: float) -> np.ndarray:
    """(n, d) ranges with no-returns set to clip_range_m and everything clipped to it."""
    d = frames[0].n_beams
    X = np.empty((len(frames), d))
    for i, f in enumerate(frames):
        if f.n_beams != d:
            raise InputError(f"frame seq={f.seq} has {f.n_beams} beams, expected {d} like the first frame")
        r = np.asarray(f.ranges_m, dtype=np.float64)
        X[i] = np.where(valid_mask(f), np.minimum(r, clip_range_m), clip_range_m)
    return X


def fit_eigenframes(frames: Sequence[Frame], n_components: int, clip_range_m: float) -> np.ndarray:
    """(n, λ) eigenframes of all frames in a PCA fitted on all of them."""
    X = scan_matrix(frames, clip_range_m)
    Xc = X - X.mean(axis=0)
    _, _, Vt = np.linalg.svd(Xc, full_matrices=False)
    return Xc @ Vt[: min(n_components, Vt.shape[0])].T


def eigen_distances(W: np.ndarray) -> np.ndarray:
    """(n, n) Euclidean distances between eigenframes W (n, λ)."""
    sq = (W * W).sum(axis=1)
    return np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2 * W @ W.T, 0.0))


class EigenNNPeer:
    name = "eigen_nn"

    def __init__(self, cfg: EigenNNConfig | None = None) -> None:
        self.cfg = cfg or EigenNNConfig()

    def run(self, frames: Sequence[Frame], eigenframes: np.ndarray | None = None) -> PeerResult:
        n = len(frames)
        best = np.full(n, -1, dtype=np.int64)
        score = np.full(n, -np.inf)
        with Timer() as timer:
            k = candidate_counts(frames, self.cfg.exclusion_m)
            W = eigenframes if eigenframes is not None else fit_eigenframes(
                frames, self.cfg.n_components, self.cfg.clip_range_m
            )
            if W.shape[0] != n:
                raise InputError(f"eigenframes have {W.shape[0]} rows but there are {n} frames")
            for t in range(n):
                kt = int(k[t])
                if kt == 0:
                    continue
                d = np.linalg.norm(W[:kt] - W[t], axis=1)
                j = int(np.argmin(d))
                best[t], score[t] = j, -d[j]
        return PeerResult(self.name, best, score, timer.ms / max(n, 1))
