"""On-road (free-space) likelihood of a roadmap: the vehicle's own path must lie on the road class.

**Extension of the thesis's energy (switchable, `LcaiConfig.road_term`).** The image likelihood of
eq 4.33–4.36 scores only where the laser hit structure. The positions the vehicle drove through are
free space as well: every beam starts there, and a UGV drives on roads ("since the vehicle is moving
on the road", thesis §4.5.3). Where no facade is in laser range (a wide avenue along a park or the
harbour: 12 of the 35 submaps of `recordings/monaco.mcap` at 8 m), this is the only appearance
information, and it is the one a roadmap draws best.

E_road = w_road · Σ_s Σ_k c(d(L(s) ⊕ p_s,k)), where p_s,k are `road_points` points of the
dead-reckoned path inside submap s (its local frame, evenly spread along the path), d is the
distance (pixels) of the projected point to the nearest pixel of the legend's road class (0 on the
road) and c is the same Gaussian + uniform mixture as the match cost (eq 4.34, per point).
The snake's force on a path point is −∇d·min(d, 1) pixels: towards the road by the distance to it,
at most one pixel (no overshoot across a narrow road), zero on the road.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from hiermap.lcai.config import LcaiConfig, LcaiError
from hiermap.lcai.energy import EnergyModel
from hiermap.lcai.image import match_cost_image
from hiermap.lcai.legend import SIM_ROADMAP_BUILDING_GRAY, SIM_ROADMAP_FREE_GRAYS, structure_gray
from hiermap.types import GeoImage


def road_gray(image: GeoImage) -> tuple[float, float] | None:
    """(low, high) grey band of the road class when the legend is known (hiermap's OSM roadmaps)."""
    if structure_gray(image) is None:
        return None
    road = min(SIM_ROADMAP_FREE_GRAYS)
    return float(road), (road + SIM_ROADMAP_BUILDING_GRAY) / 2.0 - 0.5


def road_distance(image: GeoImage, band: tuple[float, float]) -> np.ndarray:
    """(H, W) float32: distance in pixels to the nearest road pixel (grey level in band), 0 on the road."""
    lo, hi = float(band[0]), float(band[1])
    if not (0.0 <= lo <= hi <= 255.0):
        raise LcaiError(f"road_gray={band!r}: need 0 <= low <= high <= 255 (the roads' grey levels)")
    px = image.pixels
    if px.ndim == 3:
        px = cv2.cvtColor(px[..., :3], cv2.COLOR_RGB2GRAY)
    road = (px >= lo) & (px <= hi)
    if not road.any():
        raise LcaiError(f"road_gray={tuple(band)!r}: no road pixel in the image; pass the roads' grey band")
    src = np.where(road, 0, 255).astype(np.uint8)
    return cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def road_cost_and_force(
    image: GeoImage, band: tuple[float, float], sigma_px: float, outlier_ratio: float
) -> tuple[np.ndarray, np.ndarray]:
    """(cost (H, W) float32 as eq 4.34 of the road distance, force (H, W, 2) in pixel axes).

    The force is −∇d·min(d, 1): towards the road, as long as the distance to it but at most 1 pixel."""
    d = road_distance(image, band)
    gy, gx = np.gradient(d.astype(np.float64))
    norm = np.hypot(gx, gy)
    unit = np.where(norm[..., None] > 1e-9, -np.stack([gx, gy], -1) / np.maximum(norm, 1e-9)[..., None], 0.0)
    force = unit * np.minimum(d, 1.0)[..., None]  # move onto the road by the distance, at most 1 px
    return match_cost_image(d, sigma_px, outlier_ratio), force


def path_samples(paths: Sequence[np.ndarray], n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """n_points path points per submap, evenly spread over each path (k_s, 2).

    Returns (n, n_points, 2) local points and the (n,) mask of submaps that have a path."""
    out = np.zeros((len(paths), n_points, 2))
    mask = np.zeros(len(paths))
    for s, p in enumerate(paths):
        p = np.asarray(p, dtype=float).reshape(-1, 2)
        if p.shape[0] == 0:
            continue
        idx = np.round(np.linspace(0, p.shape[0] - 1, n_points)).astype(np.intp)
        out[s] = p[idx]
        mask[s] = 1.0
    return out, mask


def attach_road_term(model: EnergyModel, cfg: LcaiConfig, paths: Sequence[np.ndarray] | None) -> None:
    """Give `model` its on-road term per cfg.road_term ('auto': when the legend is known and paths given)."""
    band = cfg.road_gray if cfg.road_gray is not None else road_gray(model.image)
    if cfg.road_term == "on" and band is None:
        raise LcaiError("road_term='on': the image's legend is unknown; pass road_gray=(low, high)")
    if cfg.road_term == "off" or band is None or paths is None or cfg.road_weight <= 0:
        return
    n = model.samples.shape[0]
    if len(paths) != n:
        raise LcaiError(f"paths: {len(paths)} paths for {n} submaps; pass one per submap")
    cost, force = road_cost_and_force(model.image, band, cfg.sigma_px, cfg.outlier_ratio)
    model.road_cost, model.road_force = cost, force
    model.road_samples, model.road_mask = path_samples(paths, cfg.road_points)
    model.road_weight = cfg.road_weight
