"""The georeferenced appearance prior I (thesis §4.3.4, §4.4.1): validation, world↔pixel, sampling,
edge map (Canny, or |∇I|² of eq 4.39) and the match-cost image of eq 4.34–4.36.

Georeference (`hiermap.types.GeoImage`): pixel (row r, col c) centre is at world
`origin + R(rotation) @ [c·m_per_px, −r·m_per_px]`. Here "pixel coordinates" are float (u, v) =
(col, row), so integer values are pixel centres.

**Erratum (eq 4.39):** the thesis writes f_edge = −|∇I|² yet says it is high at edges; the snake needs
a map that is high at edges so that its gradient (and the GVF, eq 4.41) points towards them. We use
f = |∇I|² (or the blurred Canny map) normalized to [0, 1]; the potential minimised is −f.
"""

from __future__ import annotations

import cv2
import numpy as np

from hiermap.lcai.config import LcaiError
from hiermap.lcai.legend import facade_edges
from hiermap.types import GeoImage


def validate_image(image: GeoImage) -> None:
    """Raise LcaiError unless the image is a usable, georeferenced, non-blank top view."""
    if not isinstance(image, GeoImage):
        raise LcaiError(f"image: expected hiermap.types.GeoImage, got {type(image).__name__}")
    px = image.pixels
    if (
        not isinstance(px, np.ndarray)
        or px.ndim not in (2, 3)
        or (px.ndim == 3 and px.shape[2] not in (3, 4))
    ):
        shape = getattr(px, "shape", None)
        raise LcaiError(f"image.pixels: shape {shape} is not (H, W) or (H, W, 3); pass a grey or RGB image")
    if px.dtype != np.uint8:
        raise LcaiError(f"image.pixels: dtype {px.dtype}; convert to uint8 (0..255)")
    if min(px.shape[:2]) < 8:
        raise LcaiError(f"image.pixels: shape {px.shape[:2]} too small; need at least 8×8 pixels")
    org = np.asarray(image.origin_xy_m, dtype=float).reshape(-1)
    if org.shape != (2,) or not np.all(np.isfinite(org)):
        raise LcaiError(
            f"image.origin_xy_m={image.origin_xy_m!r}: no georeference; give the world (x, y) of pixel (0, 0)"
        )
    if not (np.isfinite(image.m_per_px) and image.m_per_px > 0):
        raise LcaiError(f"image.m_per_px={image.m_per_px!r}: must be a positive scale (metres per pixel)")
    if not np.isfinite(image.rotation_rad):
        raise LcaiError(f"image.rotation_rad={image.rotation_rad!r}: must be finite")
    if int(px.max()) == int(px.min()):
        raise LcaiError(
            f"image.pixels: blank (every pixel = {int(px.min())}); the image carries no appearance"
        )


def to_gray(image: GeoImage) -> np.ndarray:
    """(H, W) float32 in [0, 1]."""
    px = image.pixels
    if px.ndim == 3:
        px = cv2.cvtColor(px[..., :3], cv2.COLOR_RGB2GRAY)
    return px.astype(np.float32) / 255.0


def world_to_pixel(image: GeoImage, xy_m: np.ndarray) -> np.ndarray:
    """World points (..., 2) metres -> float pixel coordinates (..., 2) as (u=col, v=row)."""
    d = np.asarray(xy_m, dtype=float) - np.asarray(image.origin_xy_m, dtype=float)
    c, s = np.cos(image.rotation_rad), np.sin(image.rotation_rad)
    ex = c * d[..., 0] + s * d[..., 1]
    ey = -s * d[..., 0] + c * d[..., 1]
    return np.stack([ex / image.m_per_px, -ey / image.m_per_px], axis=-1)


def pixel_to_world(image: GeoImage, uv: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) as (u=col, v=row) -> world points (..., 2) metres."""
    uv = np.asarray(uv, dtype=float)
    ex, ey = uv[..., 0] * image.m_per_px, -uv[..., 1] * image.m_per_px
    c, s = np.cos(image.rotation_rad), np.sin(image.rotation_rad)
    org = np.asarray(image.origin_xy_m, dtype=float)
    return np.stack([org[0] + c * ex - s * ey, org[1] + s * ex + c * ey], axis=-1)


def world_dir_to_pixel(image: GeoImage, vec_m: np.ndarray) -> np.ndarray:
    """World displacement vectors (..., 2) metres -> pixel displacement (du, dv)."""
    c, s = np.cos(image.rotation_rad), np.sin(image.rotation_rad)
    v = np.asarray(vec_m, dtype=float)
    ex = c * v[..., 0] + s * v[..., 1]
    ey = -s * v[..., 0] + c * v[..., 1]
    return np.stack([ex / image.m_per_px, -ey / image.m_per_px], axis=-1)


def pixel_dir_to_world(image: GeoImage, duv: np.ndarray) -> np.ndarray:
    """Pixel displacement (..., 2) (du, dv) -> world displacement (..., 2) metres."""
    duv = np.asarray(duv, dtype=float)
    ex, ey = duv[..., 0] * image.m_per_px, -duv[..., 1] * image.m_per_px
    c, s = np.cos(image.rotation_rad), np.sin(image.rotation_rad)
    return np.stack([c * ex - s * ey, s * ex + c * ey], axis=-1)


def bilinear(field: np.ndarray, uv: np.ndarray, outside: float = 0.0) -> np.ndarray:
    """Bilinear sample of field (H, W) or (H, W, k) at float pixel coords (..., 2) -> (...) or (..., k).

    Points outside the image get `outside`.
    """
    h, w = field.shape[:2]
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u = np.clip(u, 0, w - 1.000001)
    v = np.clip(v, 0, h - 1.000001)
    u0 = np.floor(u).astype(np.intp)
    v0 = np.floor(v).astype(np.intp)
    fu, fv = u - u0, v - v0
    if field.ndim == 3:
        fu, fv, inside = fu[..., None], fv[..., None], inside[..., None]
    out = (
        field[v0, u0] * (1 - fu) * (1 - fv)
        + field[v0, u0 + 1] * fu * (1 - fv)
        + field[v0 + 1, u0] * (1 - fu) * fv
        + field[v0 + 1, u0 + 1] * fu * fv
    )
    return np.where(inside, out, outside)


def nearest(field: np.ndarray, uv: np.ndarray, outside: float) -> np.ndarray:
    """Nearest-pixel lookup of field (H, W) at float pixel coords (..., 2); outside -> `outside`."""
    h, w = field.shape
    u = np.rint(uv[..., 0]).astype(np.intp)
    v = np.rint(uv[..., 1]).astype(np.intp)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    flat = np.clip(v, 0, h - 1) * w + np.clip(u, 0, w - 1)
    return np.where(inside, field.reshape(-1)[flat], outside)


def _canny(gray: np.ndarray) -> np.ndarray:
    g8 = np.clip(gray * 255.0, 0, 255).astype(np.uint8)
    gx = cv2.Sobel(g8, cv2.CV_16S, 1, 0)
    gy = cv2.Sobel(g8, cv2.CV_16S, 0, 1)
    mag = np.hypot(gx.astype(np.float32), gy.astype(np.float32))
    nz = mag[mag > 0]
    hi = max(float(np.percentile(nz, 90)), 0.3 * float(nz.max())) if nz.size else 1.0
    return cv2.Canny(gx, gy, 0.4 * hi, hi, L2gradient=True) > 0


def edge_map(
    image: GeoImage,
    method: str = "gradient",
    blur_px: float = 3.0,
    structure_band: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Edges of I: (thin edge pixels (H, W) bool, f (H, W) float64 in [0, 1], high at edges).

    The image is blurred by `blur_px` (scale selection: texture finer than that is not structure).
    Thin edges (for the match cost's distance image) are Canny's on the blurred image, thresholds
    from the gradient distribution (high = max(90th percentile, 0.3 × max), low = 0.4 × high): only
    the strongest structure (road borders, building outlines) survives, not vegetation texture.
    f (for the GVF): "gradient" = |∇I|² normalized (eq 4.39), "canny" = the Canny pixels blurred by 1 pixel.
    "structure" (roadmaps, `legend.py`): the thin edges are the outline of the pixels whose grey level
    is in `structure_band` (the buildings of the legend: the facades), f = that outline blurred by 1 pixel.
    """
    if method == "structure":
        if structure_band is None:
            raise LcaiError(
                "edge_method='structure' needs structure_gray=(low, high), the buildings' grey band"
            )
        edges = facade_edges(image, structure_band)
        f = cv2.GaussianBlur(edges.astype(np.float32), (0, 0), 1.0).astype(np.float64)
        return edges, f / f.max()
    gray = to_gray(image)
    if blur_px > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), blur_px)
    edges = _canny(gray)
    if method == "canny":
        f = cv2.GaussianBlur(edges.astype(np.float32), (0, 0), 1.0).astype(np.float64)
    elif method == "gradient":
        gy, gx = np.gradient(gray.astype(np.float64))
        f = gx * gx + gy * gy
    else:
        raise LcaiError(f"edge_method={method!r}: use 'canny', 'gradient' or 'structure'")
    fmax = f.max()
    if fmax <= 0 or not edges.any():
        raise LcaiError("image.pixels: no edges found; the image carries no structure to match")
    return edges, f / fmax


def distance_px(edges: np.ndarray) -> np.ndarray:
    """Euclidean distance (H, W) float32 of each pixel to the nearest edge pixel, pixels."""
    src = np.where(edges, 0, 255).astype(np.uint8)
    return cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def match_cost_image(dist_px: np.ndarray, sigma_px: float, outlier_ratio: float) -> np.ndarray:
    """Per-pixel match cost c = −log((1−ρ)·exp(−d²/2σ²) + ρ) (eq 4.34/4.36 per sampled point), float32.

    d is the distance of a projected submap point to the nearest image edge: the residual between the
    submap's rendered appearance (a point = a structure) and the image. 0 on an edge, −log ρ far away.
    """
    g = np.exp(-(dist_px.astype(np.float64) ** 2) / (2.0 * sigma_px**2))
    return (-np.log((1.0 - outlier_ratio) * g + outlier_ratio)).astype(np.float32)


def crop_to(image: GeoImage, xy_m: np.ndarray, margin_m: float) -> GeoImage:
    """The part of the image around world points (k, 2) plus `margin_m` (georeference kept exact)."""
    uv = world_to_pixel(image, np.asarray(xy_m, dtype=float).reshape(-1, 2))
    h, w = image.pixels.shape[:2]
    pad = margin_m / image.m_per_px
    c0 = int(max(0, np.floor(uv[:, 0].min() - pad)))
    c1 = int(min(w, np.ceil(uv[:, 0].max() + pad) + 1))
    r0 = int(max(0, np.floor(uv[:, 1].min() - pad)))
    r1 = int(min(h, np.ceil(uv[:, 1].max() + pad) + 1))
    if c1 - c0 < 8 or r1 - r0 < 8 or (c0 == 0 and r0 == 0 and c1 == w and r1 == h):
        return image
    origin = pixel_to_world(image, np.array([float(c0), float(r0)]))
    return GeoImage(image.pixels[r0:r1, c0:c1], origin, image.m_per_px, image.rotation_rad, image.source)
