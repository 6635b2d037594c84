"""Render point clouds into a georeferenced top-view image (an occupancy-like stand-in for the UAV
image of thesis §4.5, and a local grid to register loop submaps against).

Occupied cells are dark (0) on a white (255) background, so the image's edges outline structure
the way a roadmap outlines roads and buildings. Georeference as in `hiermap.types.GeoImage`
(rotation 0: columns east, rows south; origin = world position of pixel (0, 0)'s centre).
"""

from __future__ import annotations

import cv2
import numpy as np

from hiermap.lcai.config import LcaiError
from hiermap.types import GeoImage


def render_points(
    points_xy_m: np.ndarray,
    m_per_px: float,
    margin_m: float = 5.0,
    dilate_px: int = 0,
    min_hits: int = 1,
    source: str = "rendered",
) -> GeoImage:
    """Points (k, 2) world metres -> GeoImage whose occupied pixels (≥ min_hits points) are black."""
    pts = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] == 0:
        raise LcaiError("render_points: no finite points to render")
    lo = pts.min(0) - margin_m
    hi = pts.max(0) + margin_m
    w = int(np.ceil((hi[0] - lo[0]) / m_per_px)) + 1
    h = int(np.ceil((hi[1] - lo[1]) / m_per_px)) + 1
    if w * h > 64_000_000:
        raise LcaiError(f"render_points: {w}×{h} pixels at m_per_px={m_per_px}; use a coarser scale")
    origin = np.array([lo[0], hi[1]])
    col = np.rint((pts[:, 0] - origin[0]) / m_per_px).astype(np.int64)
    row = np.rint((origin[1] - pts[:, 1]) / m_per_px).astype(np.int64)
    hits = np.zeros((h, w), np.int32)
    np.add.at(hits, (row, col), 1)
    occ = (hits >= min_hits).astype(np.uint8)
    if dilate_px > 0:
        occ = cv2.dilate(occ, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
    pixels = np.where(occ > 0, 0, 255).astype(np.uint8)
    return GeoImage(
        pixels=pixels, origin_xy_m=origin, m_per_px=float(m_per_px), rotation_rad=0.0, source=source
    )


def degrade(
    image: GeoImage,
    blur_px: float = 0.0,
    scale: float = 1.0,
    offset_m: tuple[float, float] = (0.0, 0.0),
    missing: tuple[float, float, float, float] | None = None,
    noise: float = 0.0,
    seed: int = 0,
) -> GeoImage:
    """A degraded copy: Gaussian blur, coarser scale (m_per_px × scale), georeference offset (the image
    is mis-registered by offset_m), a missing rectangle (fractions x0, y0, x1, y1 of the image set to
    the background) and additive grey noise (std in 0..1 units)."""
    px = image.pixels.astype(np.float32)
    if blur_px > 0:
        px = cv2.GaussianBlur(px, (0, 0), blur_px)
    m = image.m_per_px
    if scale != 1.0:
        h, w = px.shape[:2]
        px = cv2.resize(
            px, (max(8, int(round(w / scale))), max(8, int(round(h / scale)))), interpolation=cv2.INTER_AREA
        )
        m = m * scale
    if missing is not None:
        h, w = px.shape[:2]
        x0, y0, x1, y1 = missing
        px[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)] = 255.0
    if noise > 0:
        px = px + np.random.default_rng(seed).normal(0, 255.0 * noise, px.shape)
    origin = np.asarray(image.origin_xy_m, float) + np.asarray(offset_m, float)
    return GeoImage(
        np.clip(px, 0, 255).astype(np.uint8),
        origin,
        float(m),
        image.rotation_rad,
        source=f"{image.source}+degraded",
    )


def render_reference(frames, m_per_px: float = 0.1, max_range_m: float = 20.0, min_hits: int = 2) -> GeoImage:
    """Top-view image of a run's reference map: every scan rendered at its gt_pose (frames with a
    gt_pose), occupied cells dark. The stand-in UAV image for real logs whose map PNG has no
    georeference (the Radish `*-corrected.png`)."""
    from hiermap.lcai.configuration import scan_points
    from hiermap.se2 import transform_points

    pts = [
        transform_points(np.asarray(f.gt_pose, float), scan_points(f, 0.1, max_range_m))
        for f in frames
        if f.gt_pose is not None
    ]
    if not pts:
        raise LcaiError("render_reference: no frame has a gt_pose; the reference map needs ground truth")
    return render_points(
        np.concatenate(pts), m_per_px, margin_m=2.0, min_hits=min_hits, source="rendered-gt-scans"
    )
