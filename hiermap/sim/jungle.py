"""Jungle world generator: dense, unstructured vegetation around forest tracks (thesis §3.6.2, Fig 3.12).

The thesis field has "no apparent geometrical patterns" (§3.6, Fig 3.1): no walls, no corners, no
isolated poles. Here the vegetation is
* tree trunks: circles at uniformly random positions (a Poisson process thinned by a smooth random
  density field), radii log-normal around `trunk_radius_mean_m`;
* clutter: small random star-shaped polygons (bushes);
* clearings: random discs next to the tracks, free of vegetation (the laser sees far there);
* the track corridor: nothing within `road_half_width_m + margin(x)` of a centreline, where
  `margin(x)` is a smooth random field in [edge_margin_min_m, edge_margin_max_m], so the scanner
  sees ragged walls of trunks at varying distances.
Vegetation farther than the laser range from every track is dropped (it can never be hit).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree

from hiermap.sim import rng as rngs
from hiermap.sim.config import JungleConfig
from hiermap.sim.jungle_roads import make_jungle_roads
from hiermap.sim.world import World, polygons_to_segments

_FIELD_CELL_M = 12.0


def _smooth_field(rng: np.random.Generator, lo_xy: float, size_m: float, lo: float, hi: float):
    """A random field on [lo_xy, lo_xy + size_m]^2 with values in [lo, hi], correlated over ~12 m."""
    n = int(math.ceil(size_m / _FIELD_CELL_M)) + 2
    grid = rng.uniform(lo, hi, (n, n))

    def at(xy: np.ndarray) -> np.ndarray:
        ij = (np.asarray(xy, np.float64) - lo_xy) / _FIELD_CELL_M
        return map_coordinates(grid, [ij[:, 0], ij[:, 1]], order=1, mode="nearest")

    return at


def _clearings(rng: np.random.Generator, road_pts: np.ndarray, n: int, half_width: float) -> np.ndarray:
    out = np.zeros((n, 3))
    for i in range(n):
        k = int(rng.integers(1, len(road_pts) - 1))
        t = road_pts[min(k + 1, len(road_pts) - 1)] - road_pts[k - 1]
        nrm = np.array([-t[1], t[0]]) / max(np.hypot(*t), 1e-9)
        r = rng.uniform(8.0, 22.0)
        side = rng.choice([-1.0, 1.0])
        out[i] = [*(road_pts[k] + side * nrm * (half_width + 0.6 * r)), r]
    return out


def _bushes(rng: np.random.Generator, centres: np.ndarray, sizes_m: np.ndarray) -> tuple[np.ndarray, ...]:
    """Star-shaped polygons with 4..7 vertices at random angles and radii in [0.5, 1] * size."""
    n = len(centres)
    k = rng.integers(4, 8, n)
    ang = np.sort(rng.uniform(0.0, 2 * math.pi, (n, 7)), axis=1)
    rad = sizes_m[:, None] * rng.uniform(0.5, 1.0, (n, 7))
    pts = centres[:, None, :] + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=2)
    # drop the 7 - k vertices with the largest angles: still sorted, still star-shaped
    return tuple(pts[i, : k[i]] for i in range(n))


def build_jungle_world(cfg: JungleConfig) -> World:
    """Generate the world of `cfg` (deterministic in `cfg.seed`, stream WORLD)."""
    rng = rngs.stream(cfg.seed, rngs.WORLD)
    roads = make_jungle_roads(rng, cfg.world_size_m, cfg.junction_spacing_m, cfg.road_wiggle_m)
    road_pts = roads.centreline_points(0.5)
    road_tree = cKDTree(road_pts)
    reach = cfg.laser.max_range_m + cfg.road_half_width_m + 2.0
    lo, size = -reach, cfg.world_size_m + 2 * reach
    margin = _smooth_field(rng, lo, size, cfg.edge_margin_min_m, cfg.edge_margin_max_m)
    density = _smooth_field(rng, lo, size, 0.3, 1.0)
    clearings = _clearings(rng, road_pts, cfg.n_clearings, cfg.road_half_width_m)

    def admissible(xy: np.ndarray, r: np.ndarray, margin_scale: float) -> np.ndarray:
        d_road, _ = road_tree.query(xy)
        ok = (d_road - r > cfg.road_half_width_m + margin_scale * margin(xy)) & (d_road < reach)
        for cx, cy, cr in clearings:
            ok &= np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) > cr + r
        return ok

    n_tr = int(rng.poisson(cfg.trunk_density_per_m2 * size * size))
    xy = rng.uniform(lo, lo + size, (n_tr, 2))
    r = np.clip(cfg.trunk_radius_mean_m * np.exp(rng.normal(-0.125, 0.5, n_tr)), 0.04, 1.2)
    keep = admissible(xy, r, 1.0) & (rng.uniform(0.0, 1.0, n_tr) < density(xy))
    circles = np.column_stack([xy[keep], r[keep]])

    n_b = int(rng.poisson(cfg.bush_density_per_m2 * size * size))
    bxy = rng.uniform(lo, lo + size, (n_b, 2))
    bsize = rng.uniform(0.3, 1.2, n_b)
    bkeep = admissible(bxy, bsize, 0.5)
    polygons = _bushes(rng, bxy[bkeep], bsize[bkeep])
    bounds = np.array([lo, lo, lo + size, lo + size])
    return World(
        kind="jungle", bounds_xy_m=bounds, roads=roads, road_half_width_m=cfg.road_half_width_m,
        circles=circles, segments=polygons_to_segments(polygons), polygons=polygons, clearings=clearings,
        info={"trunks": str(len(circles)), "bushes": str(len(polygons)),
              "junctions": str(len(roads.nodes_xy)), "roads": str(len(roads.edges)),
              "road_length_m": f"{roads.lengths_m.sum():.0f}"},
    )
