"""Validation of an LCAI problem at the boundary (thesis Chapter 4 inputs): the submap configuration,
the clouds, the loop pairs and how much of the chain the image covers. Every failure is an
`LcaiError` naming the field and the value."""

from __future__ import annotations

import numpy as np

from hiermap.lcai.config import LcaiError
from hiermap.lcai.image import world_to_pixel
from hiermap.se2 import transform_points
from hiermap.types import GeoImage, SubmapConfiguration


def validate_problem(conf: SubmapConfiguration, clouds: list[np.ndarray]) -> None:
    poses = np.asarray(conf.poses, dtype=float)
    n = poses.shape[0] if poses.ndim == 2 else -1
    if poses.ndim != 2 or poses.shape[1] != 3 or n < 1:
        raise LcaiError(f"config.poses: shape {poses.shape}; expected (n, 3) submap origins")
    if not np.all(np.isfinite(poses)):
        raise LcaiError("config.poses: contains NaN/inf; rebuild the configuration from finite odometry")
    rel = np.asarray(conf.rel, dtype=float)
    if rel.shape != (n - 1, 3) or not np.all(np.isfinite(rel)):
        raise LcaiError(f"config.rel: shape {rel.shape} (or non-finite); expected ({n - 1}, 3)")
    cov = np.asarray(conf.rel_cov, dtype=float)
    if cov.shape != (n - 1, 3, 3) or not np.all(np.isfinite(cov)):
        raise LcaiError(f"config.rel_cov: shape {cov.shape} (or non-finite); expected ({n - 1}, 3, 3)")
    if n > 1 and np.min(np.linalg.eigvalsh(0.5 * (cov + cov.transpose(0, 2, 1)))) <= 0:
        raise LcaiError("config.rel_cov: a covariance is not positive definite; floor the variances")
    if len(np.asarray(conf.submap_ids).reshape(-1)) != n:
        raise LcaiError(f"config.submap_ids: {len(conf.submap_ids)} ids for {n} poses")
    if len(clouds) != n:
        raise LcaiError(f"clouds: {len(clouds)} clouds for {n} submaps; pass one (k, 2) array per submap")
    for s, c in enumerate(clouds):
        c = np.asarray(c)
        if c.ndim != 2 or c.shape[1] != 2 or not np.all(np.isfinite(c)):
            raise LcaiError(f"clouds[{s}]: shape {c.shape} (or non-finite); expected (k, 2) local points")
    if sum(np.asarray(c).shape[0] for c in clouds) == 0:
        raise LcaiError("clouds: every submap cloud is empty; nothing to match against the image")


def loop_indices(conf: SubmapConfiguration) -> np.ndarray:
    loops = np.asarray(conf.loops, dtype=np.int64).reshape(-1, 2)
    ids = np.asarray(conf.submap_ids, dtype=np.int64).reshape(-1)
    where = {int(v): i for i, v in enumerate(ids)}
    out = []
    for a, b in loops:
        for v in (a, b):
            if int(v) not in where:
                raise LcaiError(
                    f"config.loops: pair ({a}, {b}) names unknown submap {v}; known ids {ids[0]}..{ids[-1]}"
                )
        if a == b:
            raise LcaiError(f"config.loops: pair ({a}, {b}) joins a submap to itself")
        out.append((where[int(a)], where[int(b)]))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def coverage(image: GeoImage, poses: np.ndarray, clouds: list[np.ndarray]) -> float:
    h, w = image.pixels.shape[:2]
    inside = total = 0
    for s, c in enumerate(clouds):
        if c.shape[0] == 0:
            continue
        uv = world_to_pixel(image, transform_points(poses[s], c))
        inside += int(np.sum((uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)))
        total += c.shape[0]
    return inside / max(total, 1)
