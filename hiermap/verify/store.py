"""Per-node store of downsampled scans for geometric verification (`hiermap.verify`).

Every frame the pipeline labels is stored once: its valid beams as body-frame points (float32, at
most `max_stored_points` by an even beam stride, beams beyond `max_point_range_m` dropped), a small
appearance descriptor (`descriptor_size` quantiles of the sorted, clipped ranges: the heading-
invariant sorted-range vector of thesis §3.4 preprocessing, resampled), its node and its odometric
travelled distance and heading, the unit normals of its points (for point-to-plane ICP), its pose in
the local scan-matched chain (`hiermap.verify.context`, 24 B) and, when the free-space check is on,
its polar range profile (`hiermap.verify.freespace`, float16 per bin). Memory is about
16·max_stored_points + 4·descriptor_size + 2·freespace_bins bytes per frame plus object overhead
(≈3.9 kB at the defaults, measured before the chain pose; ≈0.4 GB for 100k frames).
"""

from __future__ import annotations

import numpy as np

from hiermap.peers.base import scan_points
from hiermap.types import Frame
from hiermap.verify.config import VerifyConfig
from hiermap.verify.register import normals, thin


def descriptor(frame: Frame, size: int, clip_m: float) -> np.ndarray:
    """(size,) float32: quantiles of the sorted ranges clipped to clip_m (no return → clip_m), metres."""
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    r = np.where(np.isfinite(r) & (r > 0.0) & (r < frame.max_range_m), r, clip_m)
    s = np.sort(np.minimum(r, clip_m))
    idx = np.round(np.linspace(0.0, len(s) - 1, size)).astype(np.int64)
    return s[idx].astype(np.float32)


def points(frame: Frame, max_points: int, max_range_m: float) -> np.ndarray:
    """(m, 2) float64 body-frame points (x forward, y left) of valid beams nearer than max_range_m,
    thinned to at most max_points by an even stride over the beams (deterministic)."""
    p = scan_points(frame)
    if len(p):
        p = p[np.hypot(p[:, 0], p[:, 1]) <= max_range_m]
    if len(p) > max_points:
        p = p[np.round(np.linspace(0.0, len(p) - 1, max_points)).astype(np.int64)]
    return p


class ScanStore:
    """Stored frames (by insertion index) with their node, travel, descriptor and points."""

    def __init__(self, cfg: VerifyConfig) -> None:
        self.cfg = cfg
        self.seqs: list[int] = []
        self.travelled_m: list[float] = []
        self._desc = np.zeros((64, cfg.descriptor_size), np.float32)
        self._desc_sq = np.zeros(64, np.float32)  # |desc|² per stored frame (global search)
        self._travel = np.zeros(64, np.float64)
        self._odom = np.zeros((64, 3), np.float64)  # dead-reckoned (x_m, y_m, theta_rad) per frame
        self._chain = np.zeros((64, 3), np.float64)  # local-chain pose per frame (hiermap.verify.context)
        self._pts: list[np.ndarray] = []
        self._nrm: list[np.ndarray] = []
        self._node_frames: dict[int, list[int]] = {}
        self._node: list[int] = []
        self._prof: list[np.ndarray | None] = []

    def __len__(self) -> int:
        return len(self.seqs)

    def add(self, seq: int, node_id: int, travelled_m: float, desc: np.ndarray, pts: np.ndarray,
            profile: np.ndarray | None = None, odom_heading_rad: float = 0.0,
            odom_xy_m: tuple[float, float] = (0.0, 0.0), chain_pose: np.ndarray | None = None) -> None:
        """Append one frame (desc: (descriptor_size,), pts: (m, 2) metres, profile: (n_bins,) float16
        polar profile of `hiermap.verify.freespace`, or None: not kept; odom_heading_rad / odom_xy_m:
        the frame's dead-reckoned pose, `Label.odom_pose`; chain_pose (3,): its pose in the local
        scan-matched chain of `hiermap.verify.context`, None: the dead-reckoned pose). Frames are added
        in travel order."""
        i = len(self.seqs)
        if i == len(self._desc):
            self._desc = np.concatenate([self._desc, np.zeros_like(self._desc)])
            self._desc_sq = np.concatenate([self._desc_sq, np.zeros_like(self._desc_sq)])
            self._travel = np.concatenate([self._travel, np.zeros_like(self._travel)])
            self._odom = np.concatenate([self._odom, np.zeros_like(self._odom)])
            self._chain = np.concatenate([self._chain, np.zeros_like(self._chain)])
        self._desc[i] = desc
        self._desc_sq[i] = float(np.dot(self._desc[i], self._desc[i]))
        self._travel[i] = float(travelled_m)
        self._odom[i] = (float(odom_xy_m[0]), float(odom_xy_m[1]), float(odom_heading_rad))
        self._chain[i] = self._odom[i] if chain_pose is None else np.asarray(chain_pose, np.float64)
        self._pts.append(np.asarray(pts, np.float32))
        self._nrm.append(normals(np.asarray(pts, np.float64))[0].astype(np.float32))
        self.seqs.append(int(seq))
        self.travelled_m.append(float(travelled_m))
        self._node_frames.setdefault(int(node_id), []).append(i)
        self._node.append(int(node_id))
        self._prof.append(None if profile is None else np.asarray(profile, np.float16))

    def nearest_of_node(self, node_id: int | list[int], desc: np.ndarray, max_travel_m: float,
                        k: int) -> list[int]:
        """Up to k stored indices of `node_id` (or of any node of a list) with travel <= max_travel_m,
        nearest to desc (stable: ties keep insertion order)."""
        nodes = [node_id] if isinstance(node_id, int) else node_id
        members = [i for n in nodes for i in self._node_frames.get(int(n), ())
                   if self.travelled_m[i] <= max_travel_m]
        idx = np.asarray(sorted(members), np.int64)
        if len(idx) == 0:
            return []
        d = ((self._desc[idx] - desc) ** 2).sum(axis=1)
        return [int(i) for i in idx[np.argsort(d, kind="stable")[:k]]]

    def nearest_global(self, desc: np.ndarray, max_travel_m: float, k: int) -> list[int]:
        """Up to k stored indices, over the whole store, with travel <= max_travel_m, nearest to desc
        (descriptor_size,) in squared Euclidean distance, nearest first (ties: insertion order).

        Vectorized: one float32 matrix-vector product ranks |d|² − 2⟨d, q⟩ over all n stored frames,
        `argpartition` keeps the k best (O(n)), and only those k are re-ranked by their exact distance;
        about 1 ms at 100k frames."""
        n = len(self.seqs)
        if n == 0 or k <= 0:
            return []
        q = np.asarray(desc, np.float32)
        rank = self._desc_sq[:n] - 2.0 * (self._desc[:n] @ q)
        rank[self._travel[:n] > max_travel_m] = np.inf
        kk = min(k, n)
        top = np.argpartition(rank, kk - 1)[:kk] if kk < n else np.arange(n)
        top = top[np.isfinite(rank[top])]
        exact = ((self._desc[top] - q) ** 2).sum(axis=1)
        return [int(i) for i in top[np.lexsort((top, exact))]]

    def odom_window(self, i: int, chain_m: float, max_travel_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Stored indices (w,) int64 whose odometric travel is within chain_m of stored frame i's and at
        most max_travel_m (i itself included when it qualifies), and their dead-reckoned poses (w, 3)
        (x_m, y_m, theta_rad): the stretch of the same pass around i, where odometry is accurate."""
        n = len(self.seqs)
        t = self._travel[:n]
        lo = int(np.searchsorted(t, t[i] - chain_m, side="left"))
        hi = int(np.searchsorted(t, min(t[i] + chain_m, max_travel_m), side="right"))
        idx = np.arange(lo, max(lo, hi), dtype=np.int64)
        return idx, self._odom[idx]

    def odom_array(self) -> np.ndarray:
        """(n, 3) dead-reckoned poses (x_m, y_m, theta_rad) of every stored frame (a view)."""
        return self._odom[: len(self.seqs)]

    def travel_array(self) -> np.ndarray:
        """(n,) odometric travel of every stored frame, metres (non-decreasing; a view)."""
        return self._travel[: len(self.seqs)]

    def chain_of(self, i: int) -> np.ndarray:
        """(3,) local-chain pose (x_m, y_m, theta_rad) of stored frame i (`hiermap.verify.context`)."""
        return self._chain[i].copy()

    def node_of(self, i: int) -> int:
        """Node id of stored frame i."""
        return self._node[i]

    def normals_of(self, i: int) -> np.ndarray:
        """(m, 2) float64 unit normals of stored frame i's points (zero rows: no normal)."""
        return self._nrm[i].astype(np.float64)

    def odom_of(self, i: int) -> np.ndarray:
        """(3,) dead-reckoned pose (x_m, y_m, theta_rad) of stored frame i."""
        return self._odom[i].copy()

    def odom_heading_of(self, i: int) -> float:
        """Dead-reckoned heading (rad) of stored frame i."""
        return float(self._odom[i, 2])

    def profile_of(self, i: int) -> np.ndarray | None:
        """(n_bins,) float16 polar profile of stored frame i (`hiermap.verify.freespace`); None: not kept."""
        return self._prof[i]

    def thinned_points_of(self, i: int, n: int) -> np.ndarray:
        """(min(m, n), 2) float64: at most n of stored frame i's points at an even stride, metres."""
        p = self._pts[i]
        return (p if len(p) <= n else p[thin(len(p), n)]).astype(np.float64)

    def points_of(self, i: int) -> np.ndarray:
        """(m, 2) float64 body-frame points of stored frame i, metres."""
        return self._pts[i].astype(np.float64)
