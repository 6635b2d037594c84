"""Georeferenced top-view images of a simulated world: the appearance prior `I` of LCAI (thesis §4).

* Jungle: what a UAV sees (RGB): dark, textured canopy (crowns over the trunks), lighter clearings,
  bright earth tracks `2 * road_half_width_m` wide.
* OSM: a roadmap like `monaco_roadmap_preview_2p4m.png` (grey): white background, buildings filled
  grey 90, roads black `road_width_m` wide.
Degradations (§4.5.8 studies blurred and coarse images): `m_per_px`, Gaussian blur (sigma in
pixels), additive Gaussian noise, and a misregistration of the stated georeference: the image is
rendered with the true georeference, then the `GeoImage` reports one rotated by `rotation_deg`
about the image centre and shifted by `offset_m`. The true georeference goes into the metadata.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from hiermap.errors import ConfigError
from hiermap.sim.config import ImageConfig
from hiermap.sim.world import World
from hiermap.types import GeoImage

_SHIFT = 4  # cv2 sub-pixel bits
_MAX_PIXELS = 40_000_000


class _Canvas:
    """World->pixel mapping with rotation 0: pixel (r, c) centre = (xmin + c s, ymax - r s)."""

    def __init__(self, bounds: np.ndarray, m_per_px: float) -> None:
        self.s = m_per_px
        self.xmin, self.ymax = float(bounds[0]), float(bounds[3])
        self.w = int(math.ceil((bounds[2] - bounds[0]) / m_per_px)) + 1
        self.h = int(math.ceil((bounds[3] - bounds[1]) / m_per_px)) + 1

    def px(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) world metres -> (n, 2) int32 cv2 points (col, row) scaled by 2**_SHIFT."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        cr = np.column_stack([(xy[:, 0] - self.xmin) / self.s, (self.ymax - xy[:, 1]) / self.s])
        return np.round(cr * (1 << _SHIFT)).astype(np.int32)

    def radius(self, r_m: float) -> int:
        return max(int(round(r_m / self.s * (1 << _SHIFT))), 1)


def _noise_field(rng: np.random.Generator, h: int, w: int, cell_px: float) -> np.ndarray:
    """Smooth zero-mean unit-ish noise (H, W) float32, correlated over `cell_px`."""
    gh, gw = max(int(h / cell_px) + 2, 2), max(int(w / cell_px) + 2, 2)
    g = rng.normal(0.0, 1.0, (gh, gw)).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)


def _polys_px(world: World, cv: _Canvas) -> list[np.ndarray]:
    if not world.polygons:
        return []
    sizes = [len(q) for q in world.polygons]
    allpx = cv.px(np.concatenate(world.polygons))
    return np.split(allpx, np.cumsum(sizes)[:-1])


def _jungle_pixels(world: World, cv: _Canvas, rng: np.random.Generator) -> np.ndarray:
    h, w = cv.h, cv.w
    tex = 0.6 * _noise_field(rng, h, w, 40.0 / cv.s) + 0.4 * _noise_field(rng, h, w, 6.0 / cv.s)
    img = np.empty((h, w, 3), np.float32)
    for ch, (base, amp) in enumerate(((38, 10), (62, 16), (30, 8))):  # RGB canopy
        img[:, :, ch] = base + amp * tex
    img = np.clip(img, 0, 255).astype(np.uint8)
    big = world.circles[world.circles[:, 2] > 0.15] if len(world.circles) else world.circles
    shade = rng.uniform(0.6, 1.4, len(big))
    crown = np.clip(big[:, 2] * rng.uniform(6.0, 12.0, len(big)), 1.0, 6.0)
    centres = cv.px(big[:, :2]).tolist()
    radii = np.maximum(np.round(crown / cv.s * (1 << _SHIFT)), 1).astype(int).tolist()
    cols = np.column_stack([30 * shade, 70 * shade, 28 * shade]).astype(int).tolist()
    for c, r, col in zip(centres, radii, cols, strict=True):
        cv2.circle(img, c, r, col, -1, cv2.LINE_AA, _SHIFT)
    for x, y, r in world.clearings:
        cv2.circle(img, tuple(cv.px([[x, y]])[0]), cv.radius(r), (112, 128, 64), -1, cv2.LINE_AA, _SHIFT)
    for q in _polys_px(world, cv):  # one call per polygon: overlaps must stay filled
        cv2.fillPoly(img, [q], (24, 48, 20), cv2.LINE_AA, _SHIFT)
    thick = max(int(round(2 * world.road_half_width_m / cv.s)), 1)
    for pl in world.roads.polylines:
        cv2.polylines(img, [cv.px(pl)], False, (186, 158, 118), thick, cv2.LINE_AA, _SHIFT)
    grain = rng.normal(0.0, 6.0, (h, w, 1)).astype(np.float32)
    return np.clip(img.astype(np.float32) + grain, 0, 255).astype(np.uint8)


def _roadmap_pixels(world: World, cv: _Canvas, road_width_m: float) -> np.ndarray:
    img = np.full((cv.h, cv.w), 255, np.uint8)
    for q in _polys_px(world, cv):
        cv2.fillPoly(img, [q], 90, cv2.LINE_AA, _SHIFT)
    thick = max(int(round(road_width_m / cv.s)), 1)
    for pl in world.roads.polylines:
        cv2.polylines(img, [cv.px(pl)], False, 0, thick, cv2.LINE_AA, _SHIFT)
    return img


def render_image(
    world: World,
    cfg: ImageConfig,
    rng: np.random.Generator,
    bounds_xy_m: np.ndarray,
    road_width_m: float | None = None,
    source: str = "",
) -> tuple[GeoImage, dict[str, str]]:
    """Render the area `bounds_xy_m` (xmin, ymin, xmax, ymax) -> (GeoImage, georeference metadata).

    Jungle worlds give (H, W, 3) RGB, OSM worlds (H, W) grey. The metadata holds the true
    georeference (`image_true_origin_xy_m`, `image_true_rotation_rad`) and the applied error.
    """
    b = np.asarray(bounds_xy_m, np.float64) + np.array([-1, -1, 1, 1]) * cfg.margin_m
    cv = _Canvas(b, cfg.m_per_px)
    if cv.w * cv.h > _MAX_PIXELS:
        raise ConfigError(
            f"image.m_per_px={cfg.m_per_px}: the image would be {cv.w} x {cv.h} px (> {_MAX_PIXELS:,}); "
            "raise m_per_px"
        )
    if world.kind == "osm":
        pix = _roadmap_pixels(world, cv, road_width_m or 2 * world.road_half_width_m)
    else:
        pix = _jungle_pixels(world, cv, rng)
    if cfg.blur_px > 0:
        pix = cv2.GaussianBlur(pix, (0, 0), cfg.blur_px)
    if cfg.noise_std > 0:
        pix = np.clip(pix + rng.normal(0.0, cfg.noise_std, pix.shape), 0, 255).astype(np.uint8)
    o_true = np.array([cv.xmin, cv.ymax])
    centre = o_true + np.array([(cv.w - 1) * cv.s, -(cv.h - 1) * cv.s]) / 2
    a = math.radians(cfg.rotation_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    origin = centre + np.asarray(cfg.offset_m, np.float64) + rot @ (o_true - centre)
    img = GeoImage(pixels=np.ascontiguousarray(pix), origin_xy_m=origin, m_per_px=cfg.m_per_px,
                   rotation_rad=a, source=source)
    meta = {
        "image_true_origin_xy_m": f"{o_true[0]:.6f},{o_true[1]:.6f}",
        "image_true_rotation_rad": "0.0",
        "image_misregistration_offset_m": f"{cfg.offset_m[0]:.6f},{cfg.offset_m[1]:.6f}",
        "image_misregistration_rotation_deg": f"{cfg.rotation_deg:.6f}",
    }
    return img, meta


def world_to_pixel(img: GeoImage, xy: np.ndarray) -> np.ndarray:
    """(n, 2) world metres -> (n, 2) float (row, col) under the image's stated georeference."""
    a = img.rotation_rad
    d = np.asarray(xy, np.float64).reshape(-1, 2) - img.origin_xy_m
    u = (math.cos(a) * d[:, 0] + math.sin(a) * d[:, 1]) / img.m_per_px
    v = (-math.sin(a) * d[:, 0] + math.cos(a) * d[:, 1]) / img.m_per_px
    return np.column_stack([-v, u])
