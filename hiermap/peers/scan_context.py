"""Scan Context adapted to 2D laser scans (G. Kim and A. Kim, "Scan Context: Egocentric Spatial
Descriptor for Place Recognition within 3D Point Cloud Map", IROS 2018).

Descriptor: the scan's points in polar bins around the sensor, `n_rings` × `n_sectors` (20 × 60
over `max_radius_m` and 360°). The paper stores the maximum point height per bin; a 2D scan has no
height, so a bin holds its **occupancy** (1 when at least one return falls in it) — the adaptation
is documented here and in docs/evaluation.md. A 180° scanner fills only the front sectors; the
empty ones are skipped by the distance, as in the paper.

Search (the paper's two stages): the **ring key** (occupancy ratio of each ring, rotation-invariant)
picks the `top_k` = 10 nearest candidates (L2); each is compared with the **column-shift cosine
distance** `d = min_n (1/N_s') Σ_j (1 − cos(c_q^j, c_c^{j+n}))` over the sectors non-empty in both,
and the candidate with the smallest d is named; confidence = −d.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import Field

from hiermap.peers.base import PeerConfig, PeerResult, Timer, candidate_counts, scan_points
from hiermap.types import Frame


class ScanContextConfig(PeerConfig):
    n_rings: int = Field(20, ge=1)
    n_sectors: int = Field(60, ge=2)
    max_radius_m: float = Field(20.0, gt=0.0, description="outer radius of the polar grid")
    top_k: int = Field(10, ge=1, description="ring-key candidates compared with the full descriptor")
    max_shift_sectors: int | None = Field(
        None, ge=0, description="largest column shift tried (None: all, as in the paper)"
    )


def scan_context(points: np.ndarray, cfg: ScanContextConfig) -> np.ndarray:
    """(n_rings, n_sectors) occupancy descriptor of body-frame points (m, 2)."""
    desc = np.zeros((cfg.n_rings, cfg.n_sectors))
    if len(points) == 0:
        return desc
    r = np.hypot(points[:, 0], points[:, 1])
    a = np.arctan2(points[:, 1], points[:, 0])  # [-pi, pi]
    keep = r < cfg.max_radius_m
    ring = np.minimum((r[keep] / cfg.max_radius_m * cfg.n_rings).astype(int), cfg.n_rings - 1)
    sector = np.minimum(((a[keep] + np.pi) / (2 * np.pi) * cfg.n_sectors).astype(int), cfg.n_sectors - 1)
    desc[ring, sector] = 1.0
    return desc


def ring_key(desc: np.ndarray) -> np.ndarray:
    """(n_rings,) fraction of occupied sectors per ring."""
    return desc.mean(axis=1)


def column_shift_distance(q: np.ndarray, c: np.ndarray, shifts: np.ndarray) -> float:
    """min over sector shifts of the mean column cosine distance.

    Columns non-empty in both scans contribute 1 − cos; a column non-empty in only one of them
    contributes 1 (the 2D adaptation: a 180° scan shifted against another must not score well on a
    sliver of overlap); columns empty in both are skipped. All shifts at once: (n_shifts, n_sectors).
    """
    n_s = q.shape[1]
    idx = (np.arange(n_s)[None, :] - np.asarray(shifts)[:, None]) % n_s  # np.roll(c, s)[:, j] = c[:, j - s]
    cs = c[:, idx]  # (rings, n_shifts, sectors)
    qn = np.linalg.norm(q, axis=0)  # (sectors,)
    cn = np.linalg.norm(cs, axis=0)  # (n_shifts, sectors)
    both = (qn[None, :] > 0) & (cn > 0)
    either = ((qn[None, :] > 0) | (cn > 0)).sum(axis=1)
    dots = np.einsum("rj,rkj->kj", q, cs)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.where(both, dots / (qn[None, :] * cn), 0.0)
    n_both = both.sum(axis=1)
    d = (np.where(both, 1.0 - cos, 0.0).sum(axis=1) + (either - n_both)) / np.maximum(either, 1)
    d = np.where(n_both > 0, d, 1.0)
    return float(min(d.min(), 1.0))


class ScanContextPeer:
    name = "scan_context"

    def __init__(self, cfg: ScanContextConfig | None = None) -> None:
        self.cfg = cfg or ScanContextConfig()

    def run(self, frames: Sequence[Frame]) -> PeerResult:
        c = self.cfg
        n = len(frames)
        best = np.full(n, -1, dtype=np.int64)
        score = np.full(n, -np.inf)
        m = c.n_sectors if c.max_shift_sectors is None else min(c.max_shift_sectors, c.n_sectors)
        shifts = np.arange(c.n_sectors) if m >= c.n_sectors else np.arange(-m, m + 1)
        with Timer() as timer:
            k = candidate_counts(frames, c.exclusion_m)
            descs = np.stack([scan_context(scan_points(f), c) for f in frames])
            keys = descs.mean(axis=2)
            for t in range(n):
                kt = int(k[t])
                if kt == 0:
                    continue
                dk = np.linalg.norm(keys[:kt] - keys[t], axis=1)
                top = np.argsort(dk, kind="stable")[: c.top_k]
                for j in top:
                    d = column_shift_distance(descs[t], descs[j], shifts)
                    if -d > score[t]:
                        best[t], score[t] = int(j), -d
        return PeerResult(self.name, best, score, timer.ms / max(n, 1))
