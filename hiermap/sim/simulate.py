"""Simulator entry points: world -> route(s) -> trajectory -> odometry + laser -> frames, plus image.

`simulate_jungle(cfg)` and `simulate_osm(path, cfg)` return one `SimResult` per vehicle; all vehicles
share the world, the world frame and the image, and each has its own random streams (route,
motion, odometry, laser noise; see `rng.py`), so results are a pure function of the config.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hiermap.sim import rng as rngs
from hiermap.sim.config import JungleConfig, LaserConfig, MotionConfig, OdometryConfig, OsmConfig
from hiermap.sim.image import render_image
from hiermap.sim.jungle import build_jungle_world
from hiermap.sim.laser import LaserNoise, RayCaster
from hiermap.sim.odometry import odometry_deltas
from hiermap.sim.route import revisit_counts, route_polyline, walk_route
from hiermap.sim.trajectory import drive, with_attitude
from hiermap.sim.world import World
from hiermap.types import Frame, GeoImage

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]  # (frames done, frames total) of the current vehicle

OSM_ATTRIBUTION = "© OpenStreetMap contributors, ODbL 1.0 (https://www.openstreetmap.org/copyright)"


@dataclass(frozen=True)
class SimResult:
    """One simulated vehicle run. `world` is shared by all vehicles of one simulation."""

    frames: list[Frame]
    image: GeoImage
    vehicle: str
    metadata: dict[str, str]
    world: World | None = field(default=None, repr=False)

    @property
    def gt_poses(self) -> np.ndarray:
        """(N, 3) ground-truth world poses."""
        return np.array([f.gt_pose for f in self.frames])


def vehicle_name(index: int) -> str:
    return f"ugv{index + 1}"


def _frames(
    world: World, centreline: np.ndarray, seed: int, k: int, laser: LaserConfig, motion: MotionConfig,
    odo: OdometryConfig, lateral_limit_m: float, length_m: float, n_frames: int | None,
    progress: Progress | None,
) -> list[Frame]:
    traj = drive(centreline, motion, rngs.stream(seed, rngs.MOTION, k), lateral_limit_m,
                 length_m=None if n_frames else length_m, n_frames=n_frames)
    traj = with_attitude(traj, rngs.stream(seed, rngs.MOTION, 100 + k), motion.rate_hz, laser.pitch_std_deg)
    deltas = odometry_deltas(traj.poses, 1.0 / motion.rate_hz, odo, rngs.stream(seed, rngs.ODOMETRY, k))
    caster, noise = RayCaster(world, laser), LaserNoise(laser, rngs.stream(seed, rngs.LASER, k))
    frames = []
    n = len(traj.stamps_s)
    for i in range(n):
        ranges = noise.apply(caster.cast(traj.poses[i]), float(traj.pitch_rad[i]), float(traj.roll_rad[i]))
        frames.append(Frame(
            seq=i, stamp_s=float(np.round(traj.stamps_s[i], 6)), ranges_m=ranges,
            angle_min_rad=laser.angle_min_rad, angle_increment_rad=laser.angle_increment_rad,
            max_range_m=laser.max_range_m, odom_delta=deltas[i].copy(), gt_pose=traj.poses[i].copy(),
        ))
        if progress is not None and (i % 100 == 0 or i == n - 1):
            progress(i + 1, n)
    return frames


def _route_meta(frames: list[Frame], steps_same_opp: tuple[int, int] | None) -> dict[str, str]:
    gt = np.array([f.gt_pose for f in frames])
    length = float(np.sum(np.hypot(*np.diff(gt[:, :2], axis=0).T))) if len(gt) > 1 else 0.0
    out = {"n_frames": str(len(frames)), "length_m": f"{length:.1f}",
           "duration_s": f"{frames[-1].stamp_s:.1f}" if frames else "0"}
    if steps_same_opp is not None:
        out["route_same_direction_revisits"] = str(steps_same_opp[0])
        out["route_opposite_direction_revisits"] = str(steps_same_opp[1])
    return out


def _route_need_m(length_m: float, n_frames: int | None, motion: MotionConfig) -> float:
    """Road length to plan: `length_m`, or enough for `n_frames` at the top speed (then cut by frames)."""
    if n_frames is None:
        return length_m
    return n_frames / motion.rate_hz * motion.speed_mps * (1 + 2 * motion.speed_variation) + 50.0


def simulate_jungle(cfg: JungleConfig | None = None, *, progress: Progress | None = None) -> list[SimResult]:
    """Simulate `cfg.vehicles` runs in one jungle world; returns one SimResult per vehicle."""
    cfg = cfg or JungleConfig()
    world = build_jungle_world(cfg)
    allpts = np.concatenate(world.roads.polylines)
    bounds = np.array([*allpts.min(axis=0), *allpts.max(axis=0)])
    image, img_meta = render_image(world, cfg.image, rngs.stream(cfg.seed, rngs.IMAGE), bounds,
                                   source=f"sim:jungle seed={cfg.seed}")
    need_m = _route_need_m(cfg.length_m, cfg.n_frames, cfg.motion)
    lateral = max(cfg.road_half_width_m - 1.0, 0.0)
    base = {"world": "jungle", "seed": str(cfg.seed), "config_json": cfg.model_dump_json(),
            "generator": "hiermap.sim", **{f"world_{k}": v for k, v in world.info.items()}, **img_meta}
    out: list[SimResult] = []
    first_edges: set[int] | None = None
    for k in range(cfg.vehicles):
        steps = walk_route(world.roads, rngs.stream(cfg.seed, rngs.ROUTE, k), need_m + 30.0, first_edges)
        if first_edges is None:
            first_edges = {e for e, _ in steps}
        frames = _frames(world, route_polyline(world.roads, steps), cfg.seed, k, cfg.laser, cfg.motion,
                         cfg.odometry, lateral, cfg.length_m, cfg.n_frames, progress)
        meta = {**base, "vehicle": vehicle_name(k), "vehicles": str(cfg.vehicles),
                **_route_meta(frames, revisit_counts(steps))}
        out.append(SimResult(frames, image, vehicle_name(k), meta, world))
        log.info("jungle vehicle %s: %d frames, %s m", vehicle_name(k), len(frames), meta["length_m"])
    return out


def simulate_osm(osm_path: str | Path, cfg: OsmConfig | None = None, *,
                 progress: Progress | None = None) -> list[SimResult]:
    """Simulate `cfg.vehicles` runs on the road graph of an OSM extract (.osm or .osm.gz)."""
    from hiermap.sim.osm import build_osm_world, tour_route

    cfg = cfg or OsmConfig()
    world = build_osm_world(osm_path, cfg.window_m, cfg.road_width_m / 2)
    bounds = np.array([-cfg.window_m, -cfg.window_m, cfg.window_m, cfg.window_m])
    image, img_meta = render_image(world, cfg.image, rngs.stream(cfg.seed, rngs.IMAGE), bounds,
                                   road_width_m=cfg.road_width_m,
                                   source=f"osm:{Path(osm_path).name} {OSM_ATTRIBUTION}")
    need_m = _route_need_m(cfg.length_m, cfg.n_frames, cfg.motion)
    base = {"world": "osm", "seed": str(cfg.seed), "config_json": cfg.model_dump_json(),
            "osm_file": Path(osm_path).name, "attribution": OSM_ATTRIBUTION, "generator": "hiermap.sim",
            **{f"world_{k}": v for k, v in world.info.items()}, **img_meta}
    out: list[SimResult] = []
    first_nodes: list[int] | None = None
    for k in range(cfg.vehicles):
        centreline, waypoints, same_opp = tour_route(world, rngs.stream(cfg.seed, rngs.ROUTE, k), need_m,
                                                     exact=cfg.n_frames is None, share=first_nodes)
        if first_nodes is None:
            first_nodes = waypoints
        frames = _frames(world, centreline, cfg.seed, k, cfg.laser, cfg.motion, cfg.odometry,
                         cfg.lateral_limit_m, cfg.length_m, cfg.n_frames, progress)
        meta = {**base, "vehicle": vehicle_name(k), "vehicles": str(cfg.vehicles),
                **_route_meta(frames, same_opp)}
        out.append(SimResult(frames, image, vehicle_name(k), meta, world))
    return out
