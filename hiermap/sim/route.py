"""Routes over a road graph that revisit places (the loop-closing situation of thesis §3.5-3.6).

`walk_route` is a random walk without U-turns that prefers roads already driven in the same
direction (most revisits in the thesis runs are in the travel direction) and sometimes takes one
in the opposite direction. A walk is accepted only if it contains at least one same-direction and
one opposite-direction revisit of a road (and, for a second vehicle, shares roads with the first).
If half of the tries find none (short routes on a sparse network), the walk may also turn around at
a junction (a tracked vehicle turns in place, see `trajectory.py`), with a small weight.
Routes are lists of `(edge, forward)` steps; `route_polyline` turns them into a centreline.
"""

from __future__ import annotations

import logging

import numpy as np

from hiermap.errors import ConfigError
from hiermap.sim.world import RoadGraph

log = logging.getLogger(__name__)

Step = tuple[int, bool]  # (edge index, True if driven from edges[e,0] to edges[e,1])


def revisit_counts(steps: list[Step]) -> tuple[int, int]:
    """(same-direction repeats, opposite-direction repeats) of roads in `steps`."""
    seen: set[Step] = set()
    same = opp = 0
    for e, fwd in steps:
        if (e, fwd) in seen:
            same += 1
        elif (e, not fwd) in seen:
            opp += 1
        seen.add((e, fwd))
    return same, opp


def _walk(
    graph: RoadGraph, rng: np.random.Generator, start: int, length_m: float, uturn_weight: float
) -> list[Step]:
    inc = graph.incident()
    node: int = start
    came: int | None = None
    steps: list[Step] = []
    driven: set[Step] = set()
    total = 0.0
    while total < length_m:
        opts = [e for e in inc[node] if e != came or uturn_weight > 0] or inc[node]
        w = []
        for e in opts:
            fwd = bool(graph.edges[e, 0] == node)
            w.append(3.0 if (e, fwd) in driven else 0.6 if (e, not fwd) in driven else 1.0)
            if e == came and len(opts) > 1:
                w[-1] = uturn_weight
        p = np.asarray(w) / np.sum(w)
        e = int(opts[int(rng.choice(len(opts), p=p))])
        fwd = bool(graph.edges[e, 0] == node)
        steps.append((e, fwd))
        driven.add((e, fwd))
        total += float(graph.lengths_m[e])
        node, came = int(graph.edges[e, 1] if fwd else graph.edges[e, 0]), e
    return steps


def walk_route(
    graph: RoadGraph,
    rng: np.random.Generator,
    length_m: float,
    must_share: set[int] | None = None,
    tries: int = 300,
) -> list[Step]:
    """A revisiting walk of at least `length_m` metres (see module doc). Deterministic given `rng`."""
    if len(graph.edges) == 0:
        raise ConfigError("the road graph has no edges: cannot plan a route")
    best: tuple[int, list[Step]] | None = None
    for attempt in range(tries):
        # first walks without U-turns; if none revisits both ways, allow a few turns in place
        uturn = 0.0 if attempt < tries // 2 else 0.15
        steps = _walk(graph, rng, int(rng.integers(len(graph.nodes_xy))), length_m, uturn)
        same, opp = revisit_counts(steps)
        shared = must_share is None or bool(must_share & {e for e, _ in steps})
        score = min(same, 1) + min(opp, 1) + int(shared)
        if score == 3:
            return steps
        if best is None or score > best[0]:
            best = (score, steps)
    assert best is not None
    log.info("no route with same- and opposite-direction revisits in %d tries (length %.0f m)",
                tries, length_m)
    return best[1]


def route_polyline(graph: RoadGraph, steps: list[Step]) -> np.ndarray:
    """(P, 2) centreline of the route, consecutive duplicate junction points removed."""
    parts = []
    for i, (e, fwd) in enumerate(steps):
        p = graph.polylines[e] if fwd else graph.polylines[e][::-1]
        parts.append(p if i == 0 else p[1:])
    return np.concatenate(parts) if parts else np.zeros((0, 2))
