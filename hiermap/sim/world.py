"""The simulated world: laser targets (circles and segments) plus the road graph the vehicle drives.

Both worlds (jungle, OSM) reduce to the same geometry, all in one world frame (x east, y north, m):
* `circles` (N, 3): tree trunks `x_m, y_m, radius_m`;
* `segments` (M, 4): polygon edges `x0, y0, x1, y1` (bushes, building outlines);
* `roads`: a graph whose edges carry centreline polylines, used for routing and for the image.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RoadGraph:
    """Undirected road graph.

    nodes_xy: (K, 2) metres; edges: (E, 2) int64 node indices; polylines[e]: (n_e, 2) centreline
    from `nodes_xy[edges[e, 0]]` to `nodes_xy[edges[e, 1]]`; lengths_m: (E,) polyline lengths.
    """

    nodes_xy: np.ndarray
    edges: np.ndarray
    polylines: tuple[np.ndarray, ...]
    lengths_m: np.ndarray

    @staticmethod
    def build(nodes_xy: np.ndarray, edges: np.ndarray, polylines: list[np.ndarray]) -> RoadGraph:
        lengths = np.array([polyline_length_m(p) for p in polylines], dtype=np.float64)
        return RoadGraph(
            np.asarray(nodes_xy, np.float64), np.asarray(edges, np.int64).reshape(-1, 2),
            tuple(np.asarray(p, np.float64) for p in polylines), lengths,
        )

    def incident(self) -> list[list[int]]:
        """incident[k]: indices of the edges touching node k."""
        out: list[list[int]] = [[] for _ in range(len(self.nodes_xy))]
        for e, (u, v) in enumerate(self.edges):
            out[int(u)].append(e)
            if v != u:
                out[int(v)].append(e)
        return out

    def centreline_points(self, step_m: float = 1.0) -> np.ndarray:
        """(P, 2) points every <= step_m along all edges (for distance queries)."""
        pts = [resample_polyline(p, step_m) for p in self.polylines if len(p) >= 2]
        return np.concatenate(pts) if pts else np.zeros((0, 2))


@dataclass(frozen=True)
class World:
    kind: str  # "jungle" | "osm"
    bounds_xy_m: np.ndarray  # (4,) xmin, ymin, xmax, ymax
    roads: RoadGraph
    road_half_width_m: float
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    polygons: tuple[np.ndarray, ...] = ()  # (n_i, 2) closed outlines (bushes / buildings), for images
    clearings: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (C, 3) x, y, radius
    info: dict[str, str] = field(default_factory=dict)


def polyline_length_m(p: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(np.asarray(p), axis=0).T))) if len(p) >= 2 else 0.0


def resample_polyline(p: np.ndarray, step_m: float) -> np.ndarray:
    """Resample an (n, 2) polyline at equal arc-length steps of at most `step_m` (keeps both ends)."""
    p = np.asarray(p, np.float64)
    seg = np.hypot(*np.diff(p, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-9])
    p, s = p[keep], np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
    if len(p) < 2:
        return p.copy()
    n = max(int(np.ceil(s[-1] / step_m)), 1)
    si = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(si, s, p[:, 0]), np.interp(si, s, p[:, 1])])


def polygons_to_segments(polygons: list[np.ndarray] | tuple[np.ndarray, ...]) -> np.ndarray:
    """(M, 4) segments of closed polygons (the last vertex connects back to the first)."""
    qs = [np.asarray(q, np.float64) for q in polygons if len(q) >= 2]
    if not qs:
        return np.zeros((0, 4))
    a = np.concatenate(qs)
    b = np.concatenate([np.roll(q, -1, axis=0) for q in qs])
    return np.hstack([a, b])
