"""LCAI entry point (thesis Chapter 4): `optimize(config, clouds, image, cfg) -> LcaiResult`.

Validates the inputs, builds the energy (eq 4.19–4.36) and the GVF field (eq 4.41), runs the GA
(§4.3) then the snake (§4.4), and reports both configurations, the energies per iteration and the
time of every stage. A chain of one submap has nothing to close: the unoptimized chain is returned
with `reason` set (defined fallback); every other bad input raises `LcaiError`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np

from hiermap.lcai.config import LcaiConfig, LcaiError
from hiermap.lcai.energy import EnergyModel, sample_clouds
from hiermap.lcai.ga import GeneticAlgorithm
from hiermap.lcai.gvf import gvf
from hiermap.lcai.image import (
    crop_to,
    distance_px,
    edge_map,
    match_cost_image,
    validate_image,
)
from hiermap.lcai.legend import resolve_edge_method
from hiermap.lcai.register import loop_relation
from hiermap.lcai.road import attach_road_term
from hiermap.lcai.snake import Snake
from hiermap.lcai.validate import coverage, loop_indices, validate_problem
from hiermap.se2 import relative, transform_points
from hiermap.types import GeoImage, SubmapConfiguration

log = logging.getLogger(__name__)


@dataclass
class LcaiResult:
    """Output of `optimize`.

    initial / after_ga / final: configurations (method "odometry", "lcai_ga", "lcai"); after_ga is
    None when the GA stage was skipped. ga_energy: best E per generation; snake_energy: E before and
    after each snake iteration. seconds: per stage ("prepare", "gvf", "ga", "snake", "total").
    loop_rel: (m, 3) the relation z_ij used for each loop. reason: "" or why nothing was optimized.
    """

    initial: SubmapConfiguration
    after_ga: SubmapConfiguration | None
    final: SubmapConfiguration
    ga_energy: np.ndarray
    snake_energy: np.ndarray
    energy_parts: dict[str, dict[str, float]]
    seconds: dict[str, float]
    config: LcaiConfig
    loop_rel: np.ndarray
    reason: str = ""
    loops_used: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    ga_generations: int = 0
    snake_iterations: int = 0
    extra: dict = field(default_factory=dict)


def _padded(clouds: list[np.ndarray], k_max: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    k = min(k_max, max(c.shape[0] for c in clouds))
    pts = np.zeros((len(clouds), k, 2))
    mask = np.zeros((len(clouds), k))
    for s, c in enumerate(clouds):
        if c.shape[0] > k:
            c = c[rng.choice(c.shape[0], k, replace=False)]
        pts[s, : c.shape[0]] = c
        mask[s, : c.shape[0]] = 1.0
    return pts, mask


def build_model(
    config: SubmapConfiguration,
    clouds: list[np.ndarray],
    image: GeoImage,
    cfg: LcaiConfig,
    loop_rel: np.ndarray | None = None,
    paths: list[np.ndarray] | None = None,
) -> tuple[EnergyModel, np.ndarray, np.ndarray]:
    """Energy model of a validated problem, edge map f (H, W) for the GVF, edge distance (H, W) pixels.

    paths: n arrays (k_s, 2), the vehicle's path in each submap's frame, for the on-road term."""
    loop_idx = loop_indices(config)
    poses0 = np.asarray(config.poses, dtype=float)
    method, band = resolve_edge_method(image, cfg.edge_method, cfg.structure_gray, "gradient")
    edges, f = edge_map(image, method, cfg.blur_px, band)
    dist = distance_px(edges)
    cost = match_cost_image(dist, cfg.sigma_px, cfg.outlier_ratio)
    outside = float(-np.log(cfg.outlier_ratio))
    if loop_rel is not None:
        z = np.asarray(loop_rel, dtype=float).reshape(-1, 3)
        if z.shape[0] != loop_idx.shape[0]:
            raise LcaiError(f"loop_rel: {z.shape[0]} relations for {loop_idx.shape[0]} loops")
    elif cfg.loop_relation == "coincide":
        z = np.zeros((loop_idx.shape[0], 3))
    else:
        z = np.zeros((loop_idx.shape[0], 3))
        keep = np.ones(loop_idx.shape[0], bool)
        for k, (i, j) in enumerate(loop_idx):
            z[k], cost_k = loop_relation(
                clouds[i],
                clouds[j],
                relative(poses0[i], poses0[j]),
                window_m=cfg.loop_window_m,
                window_rad=cfg.loop_window_rad,
            )
            keep[k] = cost_k <= cfg.loop_max_cost
            if not keep[k]:
                log.warning("loop (%d, %d) dropped: the clouds do not overlap (mean cost %.2f)", i, j, cost_k)
        loop_idx, z = loop_idx[keep], z[keep]
    samples, smask = sample_clouds(clouds, cfg.n_points, cfg.seed)
    info = np.linalg.inv(np.asarray(config.rel_cov, dtype=float))
    model = EnergyModel(
        image=image,
        cost=cost,
        outside_cost=outside,
        samples=samples,
        sample_mask=smask,
        rel_bar=np.asarray(config.rel, dtype=float),
        info=info,
        epsilon=cfg.epsilon,
        loop_idx=loop_idx,
        loop_rel=z,
        loop_info=cfg.loop_weight
        / np.array([cfg.loop_sigma_m**2, cfg.loop_sigma_m**2, cfg.loop_sigma_rad**2]),
    )
    model.loop_cap = float(cfg.loop_weight * cfg.loop_trunc**2)
    attach_road_term(model, cfg, paths)
    if cfg.start_sigma_m > 0:
        model.start_pose = poses0[0].copy()
        model.start_info = 1.0 / np.array(
            [cfg.start_sigma_m**2, cfg.start_sigma_m**2, cfg.start_sigma_rad**2]
        )
    return model, f, dist


def optimize(
    config: SubmapConfiguration,
    clouds: list[np.ndarray],
    image: GeoImage,
    cfg: LcaiConfig | None = None,
    loop_rel: np.ndarray | None = None,
    paths: list[np.ndarray] | None = None,
) -> LcaiResult:
    """Register the submap chain to the image: GA (§4.3) then GVF snake (§4.4).

    config: poses (n, 3) odometry origins L̄ in the image's world frame, rel (n-1, 3), rel_cov
    (n-1, 3, 3), loops (m, 2) submap ids. clouds: n arrays (k_s, 2) metres in each submap's frame.
    loop_rel: optional (m, 3) relation z_ij = ⊖L(i) ⊕ L(j) per loop; default per cfg.loop_relation.
    paths: optional n arrays (k_s, 2), the dead-reckoned path in each submap's frame
    (`configuration.submap_paths`), for the on-road term (`road.py`, cfg.road_term).
    """
    cfg = cfg or LcaiConfig()
    t_start = time.perf_counter()
    clouds = [
        np.asarray(c, dtype=float).reshape(-1, 2) if np.asarray(c).size == 0 else np.asarray(c, float)
        for c in clouds
    ]
    validate_problem(config, clouds)
    validate_image(image)
    loop_indices(config)  # raises on a loop naming an unknown submap
    poses0 = np.asarray(config.poses, dtype=float)
    n = poses0.shape[0]
    empty = np.zeros(0)
    if n == 1:
        res_conf = replace(config, method="lcai")
        return LcaiResult(
            config,
            None,
            res_conf,
            empty,
            empty,
            {},
            {"total": 0.0},
            cfg,
            np.zeros((0, 3)),
            reason="chain of one submap: nothing to close, returned unoptimized",
        )
    cov_share = coverage(image, poses0, clouds)
    if cov_share < cfg.min_coverage:
        raise LcaiError(
            f"image: only {cov_share:.0%} of the submap points fall inside the image "
            f"({image.pixels.shape[1]}×{image.pixels.shape[0]} px at {image.m_per_px} m/px, origin "
            f"{np.round(np.asarray(image.origin_xy_m, float), 2).tolist()}); the image must cover the "
            f"trajectory "
            f"(min_coverage={cfg.min_coverage})"
        )
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    if cfg.crop_margin_m > 0:  # GVF and edges only where the chain can go
        world_pts = np.concatenate(
            [transform_points(poses0[s], c) for s, c in enumerate(clouds) if c.shape[0]]
        )
        image = crop_to(image, np.concatenate([world_pts, poses0[:, :2]]), cfg.crop_margin_m)
    model, f, dist = build_model(config, clouds, image, cfg, loop_rel, paths)
    z = model.loop_rel
    seconds["prepare"] = time.perf_counter() - t
    parts = {"odometry": model.parts(poses0)}
    after_ga = None
    ga_E = empty
    ga_gens = 0
    poses = poses0
    if cfg.stages in ("ga+snake", "ga"):
        t = time.perf_counter()
        model_ga = replace(model, cost=match_cost_image(dist, cfg.ga_sigma_px, cfg.outlier_ratio))
        ga = GeneticAlgorithm(model_ga, cfg).run(
            poses0[0], np.asarray(config.rel, float), np.asarray(config.rel_cov)
        )
        seconds["ga"] = time.perf_counter() - t
        poses, ga_E, ga_gens = ga.poses, ga.best_history, ga.generations
        after_ga = replace(
            config,
            poses=poses,
            rel=relative(poses[:-1], poses[1:]),
            version=config.version + 1,
            method="lcai_ga",
            energy=float(model.total(poses)),
        )
        parts["lcai_ga"] = model.parts(poses)
    snake_E = empty
    snake_it = 0
    if cfg.stages in ("ga+snake", "snake") and cfg.snake_iterations > 0:
        t = time.perf_counter()
        field_px = gvf(f, cfg.gvf_mu, cfg.gvf_solver, cfg.gvf_iterations)
        seconds["gvf"] = time.perf_counter() - t
        t = time.perf_counter()
        pts, pmask = _padded(clouds, 4 * cfg.n_points, cfg.seed + 1)
        sn = Snake(model, field_px, pts, pmask, cfg, model.road_force).run(poses)
        seconds["snake"] = time.perf_counter() - t
        poses, snake_E, snake_it = sn.poses, sn.energies, sn.iterations
    if not np.all(np.isfinite(poses)):
        raise LcaiError("optimize: the optimized poses are not finite; check rel_cov and the image scale")
    ids = np.asarray(config.submap_ids, dtype=np.int64).reshape(-1)
    loops_used = ids[model.loop_idx].reshape(-1, 2)
    final = replace(
        config,
        loops=loops_used,
        poses=poses,
        rel=relative(poses[:-1], poses[1:]),
        version=config.version + 1,
        method="lcai",
        energy=float(model.total(poses)),
    )
    parts["lcai"] = model.parts(poses)
    seconds["total"] = time.perf_counter() - t_start
    return LcaiResult(
        config,
        after_ga,
        final,
        ga_E,
        snake_E,
        parts,
        seconds,
        cfg,
        z,
        loops_used=loops_used,
        ga_generations=ga_gens,
        snake_iterations=snake_it,
    )
