"""Road network of the jungle world: forest tracks with loops and T-junctions (thesis §3.6.2).

Junctions are spread by dart throwing (minimum spacing), candidate roads are the Delaunay edges
(planar, no crossings). The network is the minimum spanning tree plus extra Delaunay edges chosen
so that no junction is a dead end (every vehicle route can continue without a U-turn), loops exist,
and roads leaving one junction are at least `min_angle` apart. Each road is a wiggly centreline
(a few random sine modes across the straight line, zero at both ends), so nothing is regular.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import Delaunay

from hiermap.errors import ConfigError
from hiermap.sim.world import RoadGraph

_MIN_ANGLE_RAD = math.radians(40.0)


def _junctions(rng: np.random.Generator, size_m: float, spacing_m: float) -> np.ndarray:
    margin = 0.08 * size_m
    darts = rng.uniform(margin, size_m - margin, (4000, 2))
    pts = darts[:1]
    for p in darts[1:]:
        if np.min(np.hypot(*(pts - p).T)) >= spacing_m:
            pts = np.vstack([pts, p])
    if len(pts) < 4:
        raise ConfigError(
            f"junction_spacing_m={spacing_m} is too large for world_size_m={size_m}: fewer than 4 "
            "junctions fit; lower junction_spacing_m or raise world_size_m"
        )
    return pts


def _angle_ok(xy: np.ndarray, chosen: set[tuple[int, int]], u: int, v: int) -> bool:
    for a, b in ((u, v), (v, u)):
        d_new = math.atan2(*(xy[b] - xy[a])[::-1])
        for e in chosen:
            if a in e:
                o = e[0] if e[1] == a else e[1]
                d_old = math.atan2(*(xy[o] - xy[a])[::-1])
                if abs((d_new - d_old + math.pi) % (2 * math.pi) - math.pi) < _MIN_ANGLE_RAD:
                    return False
    return True


def _topology(rng: np.random.Generator, xy: np.ndarray) -> list[tuple[int, int]]:
    tri = Delaunay(xy)
    cand = set()
    for s in tri.simplices:
        for i in range(3):
            a, b = sorted((int(s[i]), int(s[(i + 1) % 3])))
            cand.add((a, b))
    cand_l = sorted(cand, key=lambda e: np.hypot(*(xy[e[0]] - xy[e[1]])))
    n = len(xy)
    w = [np.hypot(*(xy[a] - xy[b])) for a, b in cand_l]
    mst = minimum_spanning_tree(coo_matrix((w, ([a for a, _ in cand_l], [b for _, b in cand_l])), (n, n)))
    chosen = {tuple(sorted((int(a), int(b)))) for a, b in zip(*mst.nonzero(), strict=False)}
    deg = np.zeros(n, int)
    for a, b in chosen:
        deg[a] += 1
        deg[b] += 1
    # close dead ends first (shortest admissible edge), then a few extra loops at random
    for k in np.argsort(deg):
        if deg[k] >= 2:
            continue
        opts = [e for e in cand_l if k in e and e not in chosen]
        opts = [e for e in opts if _angle_ok(xy, chosen, *e)] or opts
        if opts:
            e = min(opts, key=lambda e: (max(deg[e[0]], deg[e[1]]) >= 3, np.hypot(*(xy[e[0]] - xy[e[1]]))))
            chosen.add(e)
            deg[e[0]] += 1
            deg[e[1]] += 1
    extra = [e for e in cand_l if e not in chosen and deg[e[0]] < 3 and deg[e[1]] < 3]
    for i in rng.permutation(len(extra))[: max(1, n // 5)]:
        e = extra[int(i)]
        if deg[e[0]] < 3 and deg[e[1]] < 3 and _angle_ok(xy, chosen, *e):
            chosen.add(e)
            deg[e[0]] += 1
            deg[e[1]] += 1
    return sorted(chosen)


def _wiggly(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, wiggle_m: float) -> np.ndarray:
    length = float(np.hypot(*(b - a)))
    s = np.linspace(0.0, 1.0, max(int(length), 2) + 1)
    normal = np.array([-(b - a)[1], (b - a)[0]]) / max(length, 1e-9)
    off = np.zeros_like(s)
    for k in (1, 2, 3):
        off += rng.normal(0.0, wiggle_m / k) * np.sin(k * math.pi * s)
    off = np.clip(off, -0.12 * length, 0.12 * length)
    return a + s[:, None] * (b - a) + off[:, None] * normal


def make_jungle_roads(
    rng: np.random.Generator, size_m: float, spacing_m: float, wiggle_m: float
) -> RoadGraph:
    """Generate the track network in the square [0, size_m]^2."""
    xy = _junctions(rng, size_m, spacing_m)
    edges = _topology(rng, xy)
    polylines = [_wiggly(rng, xy[a], xy[b], wiggle_m) for a, b in edges]
    return RoadGraph.build(xy, np.array(edges), polylines)
