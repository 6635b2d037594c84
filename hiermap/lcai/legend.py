"""Facade edge map of a roadmap: the outline of the structure class of the map's legend (thesis §4.4.1).

The thesis takes "edges" of the image I as the structure the submaps should lie on (eq 4.39, "the
edges often represent structures in the environment, e.g. roads and buildings"). In a photo the
strongest gradients are that structure. In a **roadmap** they are not: the roads are drawn as wide
black bands on white, so Canny finds the band borders, while the laser sees the building facades,
which are weaker grey-on-white or grey-on-black steps (measured on `recordings/monaco.mcap` at
ground truth: median 2.3 px from the nearest Canny edge, 30 % within 1 px).

A roadmap's legend says which colour is a building. The edge map used here is then the outline of
the pixels of that colour: exactly the facades the laser can hit (same recording: 94 % of the
ground-truth points within 1 px). Free-space classes (roads, background) give no edge between each
other. Anti-aliased road borders pass through the building grey for a pixel or two; a morphological
opening removes such thin runs before the outline is taken.

`structure_gray(image)` returns the legend's (low, high) grey band of the structure class for the
images whose legend is known: the roadmaps rendered by `hiermap.sim.image` (source "osm:...").
For another roadmap pass the band explicitly (`LcaiConfig.structure_gray`).
"""

from __future__ import annotations

import cv2
import numpy as np

from hiermap.lcai.config import LcaiError
from hiermap.types import GeoImage

#: grey levels of the roadmaps rendered by hiermap.sim.image (`_roadmap_pixels`)
SIM_ROADMAP_BUILDING_GRAY = 90
SIM_ROADMAP_FREE_GRAYS = (0, 255)  # roads, background
SIM_ROADMAP_SOURCE_PREFIX = "osm:"


def structure_gray(image: GeoImage) -> tuple[float, float] | None:
    """(low, high) grey band (0..255) of the structure class when the image's legend is known, else None.

    Known: hiermap's OSM roadmaps (grey images whose source starts with "osm:"): buildings grey 90,
    roads 0 and background 255; the band is half-way to each neighbouring level.
    """
    if image.pixels.ndim != 2 or not str(image.source).startswith(SIM_ROADMAP_SOURCE_PREFIX):
        return None
    g = SIM_ROADMAP_BUILDING_GRAY
    below = max((v for v in SIM_ROADMAP_FREE_GRAYS if v < g), default=0)
    above = min((v for v in SIM_ROADMAP_FREE_GRAYS if v > g), default=255)
    return (g + below) / 2.0, (g + above) / 2.0


def structure_mask(gray_u8: np.ndarray, band: tuple[float, float], open_px: int = 3) -> np.ndarray:
    """(H, W) bool: pixels whose grey level is in band, opened by an open_px × open_px square."""
    lo, hi = float(band[0]), float(band[1])
    if not (0.0 <= lo < hi <= 255.0):
        raise LcaiError(f"structure_gray={band!r}: need 0 <= low < high <= 255 (the structure's grey levels)")
    m = ((gray_u8 >= lo) & (gray_u8 <= hi)).astype(np.uint8)
    if open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((open_px, open_px), np.uint8))
    return m > 0


def outline(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the inner boundary of mask (mask pixels with a 4-neighbour outside the mask)."""
    m = mask.astype(np.uint8)
    inner = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)), borderType=cv2.BORDER_REPLICATE)
    return (m > 0) & (inner == 0)


def facade_edges(image: GeoImage, band: tuple[float, float], open_px: int = 3) -> np.ndarray:
    """Thin facade edges (H, W) bool of a grey roadmap: the outline of its structure class."""
    px = image.pixels
    if px.ndim == 3:
        px = cv2.cvtColor(px[..., :3], cv2.COLOR_RGB2GRAY)
    edges = outline(structure_mask(px, band, open_px))
    if not edges.any():
        raise LcaiError(
            f"structure_gray={tuple(band)!r}: no pixel of the image has a grey level in this band; "
            "pass the grey band of the buildings in the roadmap's legend"
        )
    return edges


def resolve_edge_method(
    image: GeoImage, method: str, band: tuple[float, float] | None, fallback: str
) -> tuple[str, tuple[float, float] | None]:
    """'auto' -> ('structure', band) when a band is given or the legend is known, else (fallback, None)."""
    if method != "auto":
        return method, band if method == "structure" else None
    band = band if band is not None else structure_gray(image)
    return ("structure", band) if band is not None else (fallback, None)
