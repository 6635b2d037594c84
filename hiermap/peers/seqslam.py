"""SeqSLAM-style sequence matching over eigenframes (M. Milford and G. Wyeth, "SeqSLAM: Visual
route-based navigation for sunny summer days and stormy winter nights", ICRA 2012).

Steps, on the same eigenframes as `hiermap.peers.eigen_nn`:
1. difference vector of query t against all earlier frames, `D_tj = ‖W_t − W_j‖`;
2. local contrast enhancement: each `D_tj` is normalized by the mean and standard deviation of
   `D_t·` over a window of ±`contrast_window` frames around j (the paper's patch normalization);
3. sequence search: for every candidate end frame j and velocity v (frames of the map per query
   frame; key-frames are ~1 m apart in both passes, so v ≈ 1), the score is the mean of
   `D̂_{t−i, round(j − v·i)}` for i = 0..L−1 (the query's last L frames);
4. the candidate with the lowest score is named. Confidence: the paper's uniqueness test compares
   the best score with the best one outside a window of ±`unique_window` frames around it; here
   confidence = (second best outside the window) − (best), larger = more distinctive.
Only end frames that are candidates (outside the exclusion window) are searched.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import Field

from hiermap.errors import InputError
from hiermap.peers.base import PeerConfig, PeerResult, Timer, candidate_counts
from hiermap.peers.eigen_nn import eigen_distances, fit_eigenframes
from hiermap.types import Frame


class SeqSlamConfig(PeerConfig):
    seq_len: int = Field(10, ge=1, description="L, frames in a sequence")
    velocities: tuple[float, ...] = Field((0.8, 1.0, 1.25), description="map frames per query frame")
    contrast_window: int = Field(10, ge=1, description="±frames of the contrast normalization")
    unique_window: int = Field(10, ge=0, description="±frames excluded around the best for the margin")
    n_components: int = Field(40, ge=1, description="λ of the fallback PCA")
    clip_range_m: float = Field(20.0, gt=0.0)


def contrast_normalize(D: np.ndarray, window: int) -> np.ndarray:
    """Row-wise local contrast enhancement of a difference matrix D (n, n) over ±window columns."""
    n = D.shape[1]
    c1 = np.concatenate([np.zeros((D.shape[0], 1)), np.cumsum(D, axis=1)], axis=1)
    c2 = np.concatenate([np.zeros((D.shape[0], 1)), np.cumsum(D * D, axis=1)], axis=1)
    lo = np.maximum(np.arange(n) - window, 0)
    hi = np.minimum(np.arange(n) + window + 1, n)
    cnt = (hi - lo)[None, :]
    mu = (c1[:, hi] - c1[:, lo]) / cnt
    var = np.maximum((c2[:, hi] - c2[:, lo]) / cnt - mu * mu, 0.0)
    return (D - mu) / np.maximum(np.sqrt(var), 1e-9)


class SeqSlamPeer:
    name = "seqslam"

    def __init__(self, cfg: SeqSlamConfig | None = None) -> None:
        self.cfg = cfg or SeqSlamConfig()

    def run(self, frames: Sequence[Frame], eigenframes: np.ndarray | None = None) -> PeerResult:
        c = self.cfg
        n = len(frames)
        best = np.full(n, -1, dtype=np.int64)
        score = np.full(n, -np.inf)
        with Timer() as timer:
            k = candidate_counts(frames, c.exclusion_m)
            W = eigenframes
            if W is None:
                W = fit_eigenframes(frames, c.n_components, c.clip_range_m)
            if W.shape[0] != n:
                raise InputError(f"eigenframes have {W.shape[0]} rows but there are {n} frames")
            # Row t of Dn only uses columns j < t in what follows (online); the normalization of a row
            # over its column window may look at columns up to j + window < t + window, all past or
            # near-present frames of the *map*, which a live system has once those frames arrived.
            Dn = contrast_normalize(eigen_distances(W), c.contrast_window)
            i = np.arange(c.seq_len)
            for t in range(n):
                kt = int(k[t])
                if kt == 0:
                    continue
                rows = np.maximum(t - i, 0)
                js = np.arange(kt)
                best_s = np.full(kt, np.inf)
                for v in c.velocities:
                    cols = np.clip(np.rint(js[:, None] - v * i[None, :]).astype(int), 0, None)
                    best_s = np.minimum(best_s, Dn[rows[None, :], cols].mean(axis=1))
                j = int(np.argmin(best_s))
                far = np.abs(js - j) > c.unique_window
                second = float(best_s[far].min()) if far.any() else float(best_s[j]) + 1.0
                best[t], score[t] = j, second - float(best_s[j])
        return PeerResult(self.name, best, score, timer.ms / max(n, 1))
