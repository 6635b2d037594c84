"""Range-histogram candidates verified by ICP: how 2D loop closing is done in practice.

The 10 candidates nearest to the query under the Wasserstein distance of range histograms
(`hiermap.peers.histogram`) are each aligned to the query with point-to-point ICP
(`hiermap.peers.icp`). A revisit faces within 1 rad and ICP from a single guess misses the larger
turns, so a short coarse run starts from each of a few initial rotations and the best start is
refined. The candidate with the highest verification score `inlier_ratio / max(rms_m, rms_floor_m)`
is named; that score is the confidence.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from hiermap.peers.base import PeerResult, Timer, candidate_counts, scan_points
from hiermap.peers.histogram import HistogramConfig, range_cdfs, wasserstein_to
from hiermap.peers.icp import icp, se2
from hiermap.types import Frame


class HistIcpConfig(HistogramConfig):
    top_k: int = Field(10, ge=1, description="histogram candidates passed to ICP")
    init_rotations_rad: tuple[float, ...] = Field((0.0, -0.5, 0.5), description="ICP initial rotations")
    coarse_iter: int = Field(5, ge=1, description="ICP iterations from each initial rotation")
    max_iter: int = Field(30, ge=1, description="ICP iterations refining the best start")
    max_corr_m: float = Field(1.0, gt=0.0, description="ICP correspondence gate")
    inlier_m: float = Field(0.2, gt=0.0, description="inlier distance after convergence")
    rms_floor_m: float = Field(0.02, gt=0.0, description="floor of the residual in the score")


class HistIcpPeer:
    name = "hist_icp"

    def __init__(self, cfg: HistIcpConfig | None = None) -> None:
        self.cfg = cfg or HistIcpConfig()

    def run(self, frames: Sequence[Frame]) -> PeerResult:
        c = self.cfg
        n = len(frames)
        best = np.full(n, -1, dtype=np.int64)
        score = np.full(n, -np.inf)
        with Timer() as timer:
            k = candidate_counts(frames, c.exclusion_m)
            cdfs = range_cdfs(frames, c)
            bin_m = c.max_hist_range_m / c.n_bins
            pts = [scan_points(f) for f in frames]
            trees: dict[int, cKDTree] = {}
            for t in range(n):
                if k[t] == 0:
                    continue
                d = wasserstein_to(cdfs, t, int(k[t]), bin_m)
                top = np.argsort(d, kind="stable")[: c.top_k]
                for j in top:
                    j = int(j)
                    if j not in trees:
                        trees[j] = cKDTree(pts[j]) if len(pts[j]) else None
                    if trees[j] is None:
                        continue
                    # coarse pass from every initial rotation, then refine only the best start
                    starts = [icp(pts[t], trees[j], pts[j], se2(0.0, 0.0, rot), c.coarse_iter, c.max_corr_m,
                                  c.inlier_m) for rot in c.init_rotations_rad]
                    start = max(starts, key=lambda r: (r.inlier_ratio, -r.rms_m))
                    res = icp(pts[t], trees[j], pts[j], start.T, c.max_iter, c.max_corr_m, c.inlier_m)
                    s = res.inlier_ratio / max(res.rms_m, c.rms_floor_m)
                    if s > score[t]:
                        best[t], score[t] = j, s
        return PeerResult(self.name, best, score, timer.ms / max(n, 1))
