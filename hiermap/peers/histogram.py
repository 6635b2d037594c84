"""Range histogram + 1-D Wasserstein distance: the cheap rotation-invariant floor among the peers.

A scan is summarised by the normalized histogram of its valid ranges (a descriptor that ignores the
bearing of each beam, hence rotation-invariant; cf. Bosse & Zlot's and Granström et al.'s range
histogram features for 2D laser place recognition). Two histograms are compared with the
Earth-Mover / Wasserstein-1 distance on the line, `W1 = Σ_b |CDF_a(b) − CDF_b(b)| · Δb` (m).
At query t the candidate with the smallest distance is named; confidence = −W1.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import Field

from hiermap.peers.base import PeerConfig, PeerResult, Timer, candidate_counts, valid_mask
from hiermap.types import Frame


class HistogramConfig(PeerConfig):
    n_bins: int = Field(80, ge=4, description="histogram bins over [0, max_hist_range_m]")
    max_hist_range_m: float = Field(20.0, gt=0.0, description="ranges beyond are put in the last bin")


def range_cdfs(frames: Sequence[Frame], cfg: HistogramConfig) -> np.ndarray:
    """(n, n_bins) cumulative normalized range histograms of the valid beams."""
    edges = np.linspace(0.0, cfg.max_hist_range_m, cfg.n_bins + 1)
    out = np.zeros((len(frames), cfg.n_bins))
    for i, f in enumerate(frames):
        r = np.asarray(f.ranges_m, dtype=np.float64)[valid_mask(f)]
        if len(r):
            h, _ = np.histogram(np.minimum(r, cfg.max_hist_range_m - 1e-9), bins=edges)
            out[i] = np.cumsum(h) / len(r)
    return out


def wasserstein_to(cdfs: np.ndarray, q: int, k: int, bin_m: float) -> np.ndarray:
    """(k,) W1 distances (m) of frame q's histogram to frames 0..k−1."""
    return np.abs(cdfs[:k] - cdfs[q]).sum(axis=1) * bin_m


class RangeHistogramPeer:
    """Single-scan nearest neighbour under the 1-D Wasserstein distance of range histograms."""

    name = "histogram"

    def __init__(self, cfg: HistogramConfig | None = None) -> None:
        self.cfg = cfg or HistogramConfig()

    def run(self, frames: Sequence[Frame]) -> PeerResult:
        n = len(frames)
        best = np.full(n, -1, dtype=np.int64)
        score = np.full(n, -np.inf)
        with Timer() as timer:
            k = candidate_counts(frames, self.cfg.exclusion_m)
            cdfs = range_cdfs(frames, self.cfg)
            bin_m = self.cfg.max_hist_range_m / self.cfg.n_bins
            for t in range(n):
                if k[t] == 0:
                    continue
                d = wasserstein_to(cdfs, t, int(k[t]), bin_m)
                j = int(np.argmin(d))
                best[t], score[t] = j, -d[j]
        return PeerResult(self.name, best, score, timer.ms / max(n, 1))
