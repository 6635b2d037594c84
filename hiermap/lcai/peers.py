"""Peers of LCAI for evaluation (thesis §4.5.6 and Fig 4.24): pose-graph loop closing without the
image ("mapping only") and with per-submap image registration priors ("Kümmerle-style", after
Kümmerle et al., *Large scale graph-based SLAM using aerial images as prior information*, 2011).

Both build a gtsam Pose2 factor graph over the submap origins: a prior on L(0) (the known start),
a between factor x̄_s with covariance P_s per consecutive pair, a between factor z_ij per loop pair
(the same relation LCAI's penalty C uses), solved by Levenberg–Marquardt. The Kümmerle-style peer
adds, for every submap whose cloud registers well to the image's edges (exhaustive local search
around the mapping-only estimate, `register.register_to_cost`), a Huber-robust Pose2 prior at the
registered pose. gtsam is imported lazily (optional dependency `hiermap[peers]`).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hiermap.lcai.config import LcaiError
from hiermap.lcai.legend import resolve_edge_method
from hiermap.lcai.register import fine_steps, image_cost, register_to_cost
from hiermap.types import GeoImage, SubmapConfiguration


class PeerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    start_sigma_m: float = Field(0.5, gt=0, description="prior on L(0), metres")
    start_sigma_rad: float = Field(0.05, gt=0)
    loop_sigma_m: float = Field(0.5, gt=0, description="between-factor noise of a loop pair")
    loop_sigma_rad: float = Field(0.05, gt=0)
    register_window_m: float = Field(8.0, gt=0, description="Kümmerle: search window per submap")
    register_window_rad: float = Field(0.25, gt=0)
    register_points: int = Field(150, ge=10, description="Kümmerle: points per submap used to register")
    register_max_cost: float = Field(0.8, gt=0, description="Kümmerle: accept a registration below this")
    prior_sigma_m: float = Field(0.5, gt=0, description="Kümmerle: prior noise of a registered submap")
    prior_sigma_rad: float = Field(0.03, gt=0)
    sigma_px: float = 1.5
    outlier_ratio: float = 0.2
    edge_method: str = Field(
        "auto", description="Kümmerle: edge map as LcaiConfig.edge_method; 'auto' falls back to 'canny'"
    )
    structure_gray: tuple[float, float] | None = None
    blur_px: float = 2.0


def _gtsam():
    try:
        import gtsam
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise LcaiError("peers: gtsam is not installed; pip install 'hiermap[peers]'") from exc
    return gtsam


def pose_graph(
    config: SubmapConfiguration,
    loop_rel: np.ndarray,
    cfg: PeerConfig | None = None,
    priors: list[tuple[int, np.ndarray]] | None = None,
) -> np.ndarray:
    """Levenberg–Marquardt optimum (n, 3) of the submap pose graph; priors: (index, pose (3,)) list."""
    gtsam = _gtsam()
    cfg = cfg or PeerConfig()
    poses = np.asarray(config.poses, dtype=float)
    n = poses.shape[0]
    g = gtsam.NonlinearFactorGraph()
    init = gtsam.Values()
    for s in range(n):
        init.insert(s, gtsam.Pose2(*poses[s]))
    g.add(
        gtsam.PriorFactorPose2(
            0,
            gtsam.Pose2(*poses[0]),
            gtsam.noiseModel.Diagonal.Sigmas(
                np.array([cfg.start_sigma_m, cfg.start_sigma_m, cfg.start_sigma_rad])
            ),
        )
    )
    for s in range(1, n):
        g.add(
            gtsam.BetweenFactorPose2(
                s - 1,
                s,
                gtsam.Pose2(*config.rel[s - 1]),
                gtsam.noiseModel.Gaussian.Covariance(np.asarray(config.rel_cov[s - 1])),
            )
        )
    ids = {int(v): i for i, v in enumerate(np.asarray(config.submap_ids).reshape(-1))}
    loop_noise = gtsam.noiseModel.Diagonal.Sigmas(
        np.array([cfg.loop_sigma_m, cfg.loop_sigma_m, cfg.loop_sigma_rad])
    )
    for (a, b), z in zip(
        np.asarray(config.loops).reshape(-1, 2), np.asarray(loop_rel).reshape(-1, 3), strict=True
    ):
        if int(a) not in ids or int(b) not in ids:
            raise LcaiError(f"config.loops: pair ({a}, {b}) names an unknown submap")
        g.add(gtsam.BetweenFactorPose2(ids[int(a)], ids[int(b)], gtsam.Pose2(*z), loop_noise))
    if priors:
        huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
        base = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([cfg.prior_sigma_m, cfg.prior_sigma_m, cfg.prior_sigma_rad])
        )
        robust = gtsam.noiseModel.Robust.Create(huber, base)
        for s, p in priors:
            g.add(gtsam.PriorFactorPose2(int(s), gtsam.Pose2(*p), robust))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    res = gtsam.LevenbergMarquardtOptimizer(g, init, params).optimize()
    out = np.array([[res.atPose2(s).x(), res.atPose2(s).y(), res.atPose2(s).theta()] for s in range(n)])
    if not np.all(np.isfinite(out)):
        raise LcaiError("peers: the pose graph diverged (non-finite poses); check rel_cov")
    return out


def mapping_only(
    config: SubmapConfiguration, loop_rel: np.ndarray, cfg: PeerConfig | None = None
) -> np.ndarray:
    """Loop closing with mapping information only (thesis §4.5.6): poses (n, 3)."""
    return pose_graph(config, loop_rel, cfg)


def kummerle(
    config: SubmapConfiguration,
    clouds: list[np.ndarray],
    image: GeoImage,
    loop_rel: np.ndarray,
    cfg: PeerConfig | None = None,
) -> tuple[np.ndarray, int]:
    """Pose graph + image-registration priors: poses (n, 3) and the number of priors used."""
    cfg = cfg or PeerConfig()
    base = pose_graph(config, loop_rel, cfg)
    method, band = resolve_edge_method(image, cfg.edge_method, cfg.structure_gray, "canny")
    cost = image_cost(image, method, cfg.blur_px, cfg.sigma_px, cfg.outlier_ratio, band)
    outside = float(-np.log(cfg.outlier_ratio))
    levels = fine_steps(image, cfg.register_window_m)
    priors = []
    rng = np.random.default_rng(0)
    for s, cloud in enumerate(clouds):
        if cloud.shape[0] < 10:
            continue
        if cloud.shape[0] > cfg.register_points:
            cloud = cloud[rng.choice(cloud.shape[0], cfg.register_points, replace=False)]
        p, c = register_to_cost(
            cloud, base[s], image, cost, outside, cfg.register_window_m, cfg.register_window_rad, levels
        )
        if c < cfg.register_max_cost:
            priors.append((s, p))
    return pose_graph(config, loop_rel, cfg, priors), len(priors)
