"""Rigid registration of one point cloud to a match-cost image by exhaustive local search.

Used (1) by the Kümmerle-style peer, which turns each submap's registration to the image edges into
an absolute pose prior, and (2) to estimate the relation z_ij a loop (i ≡ j) implies, by registering
cloud j to a grid rendered from cloud i. Coarse-to-fine grid search over (Δx, Δy, Δθ) around an
initial pose, minimizing the mean per-point cost (eq 4.34 form), vectorized over candidate poses.
"""

from __future__ import annotations

import numpy as np

from hiermap.lcai.image import bilinear, distance_px, edge_map, match_cost_image, world_to_pixel
from hiermap.lcai.render import render_points
from hiermap.se2 import relative, transform_points
from hiermap.types import GeoImage


def register_to_cost(
    points: np.ndarray,
    pose0: np.ndarray,
    image: GeoImage,
    cost: np.ndarray,
    outside_cost: float,
    window_m: float = 10.0,
    window_rad: float = 0.2,
    levels: int = 3,
) -> tuple[np.ndarray, float]:
    """Best pose (3,) of local points (k, 2) in the image within the window around pose0; its mean cost."""
    pose = np.asarray(pose0, dtype=float).copy()
    if points.shape[0] == 0:
        return pose, float(outside_cost)
    step_m, step_r = window_m / 4.0, window_rad / 4.0
    half_m, half_r = window_m, window_rad
    best_c = np.inf
    for _ in range(levels):
        dx = np.arange(-half_m, half_m + 1e-9, step_m)
        dr = np.arange(-half_r, half_r + 1e-9, step_r)
        gx, gy, gr = np.meshgrid(dx, dx, dr, indexing="ij")
        cand = pose + np.stack([gx.ravel(), gy.ravel(), gr.ravel()], axis=1)
        uv = world_to_pixel(image, transform_points(cand, points[None]))
        c = bilinear(cost, uv, outside=outside_cost).mean(axis=-1)
        i = int(np.argmin(c))
        pose, best_c = cand[i], float(c[i])
        half_m, half_r = step_m, step_r
        step_m, step_r = step_m / 4.0, step_r / 4.0
    return pose, best_c


def fine_steps(image: GeoImage, window_m: float) -> int:
    """Levels so the final translation step is below a quarter pixel."""
    levels, step = 1, window_m / 4.0
    while step > image.m_per_px / 4.0 and levels < 6:
        step /= 4.0
        levels += 1
    return levels


def loop_relation(
    cloud_i: np.ndarray,
    cloud_j: np.ndarray,
    rel0: np.ndarray,
    m_per_px: float = 0.2,
    window_m: float = 6.0,
    window_rad: float = 0.35,
    sigma_px: float = 1.5,
) -> tuple[np.ndarray, float]:
    """z_ij = ⊖L(i) ⊕ L(j) that lays cloud j onto cloud i, searched around rel0 (3,) (odometry guess).

    Returns (z (3,), mean cost in [0, −log 0.2]); a high cost means the clouds do not overlap.
    """
    if cloud_i.shape[0] < 3 or cloud_j.shape[0] < 3:
        return np.asarray(rel0, float).copy(), float("inf")  # nothing to register: the loop is dropped
    grid = render_points(cloud_i, m_per_px, margin_m=window_m + 2.0, dilate_px=0)
    edges = grid.pixels == 0
    dist = distance_px(edges)
    cost = match_cost_image(dist, sigma_px, 0.2)
    outside = float(-np.log(0.2))
    levels = fine_steps(grid, window_m)
    z, c = register_to_cost(
        cloud_j, np.asarray(rel0, float), grid, cost, outside, window_m, window_rad, levels
    )
    return relative(np.zeros(3), z), c


def image_cost(
    image: GeoImage,
    method: str,
    blur_px: float,
    sigma_px: float,
    outlier: float,
    structure_band: tuple[float, float] | None = None,
) -> np.ndarray:
    """Match-cost image of `image` (helper for peers)."""
    edges, _ = edge_map(image, method, blur_px, structure_band)
    return match_cost_image(distance_px(edges), sigma_px, outlier)
