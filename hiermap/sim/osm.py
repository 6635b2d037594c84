"""OSM world: a real road graph and building outlines from an OpenStreetMap XML extract (LCAI, §4.5).

Parsing is streaming (`xml.etree.ElementTree.iterparse`, gzip detected by magic bytes), stdlib only.
Projection (as `osm_roadmap_fixtures/SOURCES.md`): local equirectangular around the median of the
building nodes, `x_east = (lon - lon0) 111320 cos(lat0)`, `y_north = (lat - lat0) 111320`.
* Roads: ways with a `highway` tag except footway/steps/path/cycleway/pedestrian/track/service
  (and non-roads such as elevator, platform, construction, proposed); tunnels are dropped (a top
  view does not show them, and the laser would see no walls). One-way restrictions are ignored:
  the vehicle is a test UGV, not traffic. Only edges with both ends inside the +-window square.
* Buildings: closed ways with a `building` tag, as polygons (relations/multipolygons are skipped).
`tour_route` drives shortest-path tours `w0 -> w1 -> w2 -> w0 -> w1 -> w0` (scipy csgraph Dijkstra)
over the largest connected component: the loop, a same-direction revisit of `w0 -> w1`, and the way
back `w1 -> w0` in the opposite direction (a turn in place at `w1`).
"""

from __future__ import annotations

import gzip
import logging
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from hiermap.errors import InputError
from hiermap.sim.world import RoadGraph, World, polygons_to_segments

log = logging.getLogger(__name__)

EXCLUDED_HIGHWAYS = frozenset({
    "footway", "steps", "path", "cycleway", "pedestrian", "track", "service",
    "elevator", "platform", "bus_stop", "construction", "proposed", "corridor", "bridleway", "abandoned",
})
_M_PER_DEG = 111320.0


def _open(path: Path):
    with open(path, "rb") as fh:
        magic = fh.read(2)
    return gzip.open(path, "rb") if magic == b"\x1f\x8b" else open(path, "rb")


Ways = list[tuple[list[int], dict[str, str]]]


def parse_osm(path: str | Path) -> tuple[dict[int, tuple[float, float]], Ways]:
    """-> (node id -> (lat, lon), [(node refs, tags)] of every way)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"osm file {str(p)!r} does not exist: pass an .osm or .osm.gz extract")
    nodes: dict[int, tuple[float, float]] = {}
    ways: list[tuple[list[int], dict[str, str]]] = []
    try:
        with _open(p) as fh:
            for _, el in ET.iterparse(fh, events=("end",)):
                if el.tag == "node":
                    nodes[int(el.get("id"))] = (float(el.get("lat")), float(el.get("lon")))
                    el.clear()
                elif el.tag == "way":
                    refs = [int(nd.get("ref")) for nd in el.iter("nd")]
                    tags = {t.get("k"): t.get("v") for t in el.iter("tag")}
                    ways.append((refs, tags))
                    el.clear()
                elif el.tag == "relation":
                    el.clear()
    except (ET.ParseError, OSError, EOFError, TypeError, ValueError) as exc:
        raise InputError(
            f"osm file {str(p)!r} is not valid OSM XML ({exc}): pass an OSM 0.6 extract"
        ) from exc
    if not nodes:
        raise InputError(f"osm file {str(p)!r} has no <node> elements: pass an OSM 0.6 extract")
    return nodes, ways


def build_osm_world(path: str | Path, window_m: float, road_half_width_m: float) -> World:
    """Project, filter and assemble the world of an OSM extract (see module doc)."""
    nodes, ways = parse_osm(path)
    bnodes = [r for refs, tags in ways if "building" in tags for r in refs if r in nodes]
    ref_ids = bnodes or list(nodes)
    lat0 = float(np.median([nodes[r][0] for r in ref_ids]))
    lon0 = float(np.median([nodes[r][1] for r in ref_ids]))
    kx = _M_PER_DEG * math.cos(math.radians(lat0))

    def xy(r: int) -> tuple[float, float]:
        lat, lon = nodes[r]
        return ((lon - lon0) * kx, (lat - lat0) * _M_PER_DEG)

    index: dict[int, int] = {}
    pts: list[tuple[float, float]] = []
    edges: list[tuple[int, int]] = []
    polygons: list[np.ndarray] = []
    for refs, tags in ways:
        hw = tags.get("highway")
        drivable = hw and hw not in EXCLUDED_HIGHWAYS and tags.get("area") != "yes"
        if drivable and tags.get("tunnel", "no") == "no":
            chain = [r for r in refs if r in nodes]
            for a, b in zip(chain[:-1], chain[1:], strict=False):
                pa, pb = xy(a), xy(b)
                if a == b or max(abs(pa[0]), abs(pa[1]), abs(pb[0]), abs(pb[1])) > window_m:
                    continue
                for r, pr in ((a, pa), (b, pb)):
                    if r not in index:
                        index[r] = len(pts)
                        pts.append(pr)
                edges.append((index[a], index[b]))
        elif "building" in tags and len(refs) >= 4 and refs[0] == refs[-1]:
            ring = np.array([xy(r) for r in refs[:-1] if r in nodes])
            if len(ring) >= 3 and np.abs(ring).min(axis=0).max() <= window_m + 100.0:
                polygons.append(ring)
    if not edges:
        raise InputError(
            f"osm file {str(path)!r} has no drivable highway inside +-{window_m} m of the centre: "
            "raise window_m or use another extract"
        )
    nxy = np.array(pts)
    e = np.array(sorted(set(tuple(sorted(t)) for t in edges)), np.int64)
    roads = RoadGraph.build(nxy, e, [nxy[[a, b]] for a, b in e])
    polys = tuple(polygons)
    w = window_m
    return World(
        kind="osm", bounds_xy_m=np.array([-w, -w, w, w]), roads=roads, road_half_width_m=road_half_width_m,
        segments=polygons_to_segments(polys), polygons=polys,
        info={"lat0": f"{lat0:.7f}", "lon0": f"{lon0:.7f}", "buildings": str(len(polys)),
              "road_edges": str(len(e)), "road_length_m": f"{roads.lengths_m.sum():.0f}",
              "projection": "local equirectangular x=(lon-lon0)*111320*cos(lat0), y=(lat-lat0)*111320"},
    )


def _path(pred: np.ndarray, a: int, b: int) -> list[int]:
    out = [b]
    while out[-1] != a:
        nxt = int(pred[out[-1]])
        if nxt < 0:
            return []
        out.append(nxt)
    return out[::-1]


def tour_route(
    world: World, rng: np.random.Generator, need_m: float, exact: bool,
    share: list[int] | None = None, tries: int = 150,
) -> tuple[np.ndarray, list[int], tuple[int, int]]:
    """-> (centreline (P, 2), waypoints [w0, w1, w2], (same-, opposite-direction revisited edges)).

    exact: aim at [0.9, 1.1] * need_m (the run is cut at length_m), else [1.0, 1.4] * need_m.
    share: waypoints of another vehicle; this tour then starts at its `w1` (a shared place).
    """
    g = world.roads
    n = len(g.nodes_xy)
    adj = coo_matrix((g.lengths_m, (g.edges[:, 0], g.edges[:, 1])), (n, n)).tocsr()
    _, comp = connected_components(adj, directed=False)
    big = np.bincount(comp).argmax()
    deg = np.bincount(g.edges.ravel(), minlength=n)
    junctions = np.nonzero((comp == big) & (deg >= 3))[0]
    if len(junctions) < 3:
        raise InputError("the OSM road graph has fewer than 3 junctions inside the window: enlarge window_m")
    lo, hi = (0.9, 1.1) if exact else (1.0, 1.4)
    best: tuple[float, list[int], list[int]] | None = None
    for _ in range(tries):
        w0 = int(share[1]) if share else int(rng.choice(junctions))
        d0 = np.hypot(*(g.nodes_xy[junctions] - g.nodes_xy[w0]).T)
        near = junctions[(d0 > 0.05 * need_m) & (d0 < 0.25 * need_m)]
        if len(near) < 2:
            continue
        w1, w2 = (int(v) for v in rng.choice(near, 2, replace=False))
        dist, pred = dijkstra(adj, directed=False, indices=[w0, w1, w2], return_predecessors=True)
        legs = [(0, w0, w1), (1, w1, w2), (2, w2, w0), (0, w0, w1), (1, w1, w0)]
        if not np.isfinite(dist[:, [w0, w1, w2]]).all():
            continue
        nodes_seq: list[int] = [w0]
        for i, a, b in legs:
            nodes_seq += _path(pred[i], a, b)[1:]
        loop_len = len(_path(pred[0], w0, w1)) + len(_path(pred[1], w1, w2)) + len(_path(pred[2], w2, w0)) - 3
        loop_seq = nodes_seq[: loop_len + 1]
        loop_edges = {tuple(sorted(t)) for t in zip(loop_seq[:-1], loop_seq[1:], strict=False)}
        if len(loop_edges) < 0.8 * loop_len:  # legs of the loop overlap: not a real loop
            continue
        length = float(dist[0, w1] * 2 + dist[1, w2] + dist[2, w0] + dist[1, w0])
        err = 0.0 if lo * need_m <= length <= hi * need_m else min(abs(length - lo * need_m),
                                                                   abs(length - hi * need_m))
        if best is None or err < best[0]:
            best = (err, nodes_seq, [w0, w1, w2])
        if err == 0.0:
            break
    if best is None:
        raise InputError(f"no loop tour of ~{need_m:.0f} m found in the OSM road graph: change length_m")
    if best[0] > 0:
        log.warning("OSM tour length off the target %.0f m by %.0f m", need_m, best[0])
    seq = best[1]
    seen: set[tuple[int, int]] = set()
    same = opp = 0
    for t in zip(seq[:-1], seq[1:], strict=False):
        same += t in seen
        opp += (t[1], t[0]) in seen and t not in seen
        seen.add(t)
    return g.nodes_xy[seq], best[2], (same, opp)
