"""Submap configuration Φ = {X̄, P, M} from odometry and segmentation labels (thesis §4.2.1, §4.5.2–4.5.3).

* Submap origin = dead-reckoned pose at the submap's first frame (§4.5.2).
* x̄_s = ⊖L̄(s-1) ⊕ L̄(s) between consecutive origins (eq 4.9).
* P_s = diag(ς_x|Δx|, ς_y|Δy|, ς_γ|Δγ|) with a floor so no variance is zero (§4.5.3).
* M_s = the submap's scan points in its local frame, subsampled to a bounded number (§4.5.2).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hiermap.lcai.config import ConfigurationConfig, LcaiError
from hiermap.se2 import compose, relative, transform_points
from hiermap.types import Frame, Label, SubmapConfiguration


def dead_reckon(frames: Sequence[Frame], start_pose: np.ndarray | None = None) -> np.ndarray:
    """Integrate `odom_delta` of every frame -> (n, 3) poses; frame 0 sits at `start_pose` (default 0)."""
    poses = np.zeros((len(frames), 3))
    pose = np.zeros(3) if start_pose is None else np.asarray(start_pose, dtype=float).copy()
    for i, fr in enumerate(frames):
        if i > 0:
            pose = compose(pose, np.asarray(fr.odom_delta, dtype=float))
        poses[i] = pose
    return poses


def scan_points(frame: Frame, min_range_m: float = 0.1, max_point_range_m: float = np.inf) -> np.ndarray:
    """Valid beams of a scan as body-frame points (k, 2), metres (max-range, NaN and beams beyond
    `max_point_range_m` dropped)."""
    r = np.asarray(frame.ranges_m, dtype=float)
    ang = frame.angle_min_rad + frame.angle_increment_rad * np.arange(r.shape[0])
    ok = np.isfinite(r) & (r > min_range_m) & (r < 0.999 * frame.max_range_m) & (r <= max_point_range_m)
    return np.stack([r[ok] * np.cos(ang[ok]), r[ok] * np.sin(ang[ok])], axis=1)


def synthetic_covariance(rel: np.ndarray, cfg: ConfigurationConfig) -> np.ndarray:
    """P_s of §4.5.3 for x̄ (m, 3) -> (m, 3, 3) diagonal, with variance floors."""
    rel = np.asarray(rel, dtype=float).reshape(-1, 3)
    var = np.stack(
        [
            np.maximum(cfg.sigma_x_per_m * np.abs(rel[:, 0]), cfg.var_floor_xy_m2),
            np.maximum(cfg.sigma_y_per_m * np.abs(rel[:, 1]), cfg.var_floor_xy_m2),
            np.maximum(cfg.sigma_theta_per_rad * np.abs(rel[:, 2]), cfg.var_floor_theta_rad2),
        ],
        axis=1,
    )
    cov = np.zeros((rel.shape[0], 3, 3))
    idx = np.arange(3)
    cov[:, idx, idx] = var
    return cov


def _submap_starts(labels: Sequence[Label]) -> tuple[np.ndarray, np.ndarray]:
    ids = np.array([lb.submap_id for lb in labels], dtype=np.int64)
    if ids.size == 0:
        raise LcaiError("labels: empty; pass one Label per frame (from hiermap.segmentation.Segmenter)")
    if np.any(np.diff(ids) < 0):
        bad = int(np.nonzero(np.diff(ids) < 0)[0][0]) + 1
        raise LcaiError(f"labels[{bad}].submap_id={ids[bad]} decreases; submap ids must be non-decreasing")
    starts = np.concatenate([[0], np.nonzero(np.diff(ids) != 0)[0] + 1])
    return ids[starts], starts


def build_configuration(
    frames: Sequence[Frame],
    labels: Sequence[Label],
    cfg: ConfigurationConfig | None = None,
    start_pose: np.ndarray | None = None,
) -> tuple[SubmapConfiguration, list[np.ndarray]]:
    """Configuration + clouds from frames and their labels (one Label per frame, same order).

    start_pose: world pose (3,) of the first frame (the image's north-east frame); default (0, 0, 0).
    Returns the SubmapConfiguration (poses (n, 3) = L̄(s), rel (n-1, 3), rel_cov (n-1, 3, 3)) and
    clouds: list of n arrays (n_i, 2) of points in each submap's local frame, metres.
    """
    cfg = cfg or ConfigurationConfig()
    if len(frames) != len(labels):
        raise LcaiError(f"labels: {len(labels)} labels for {len(frames)} frames; pass one label per frame")
    submap_ids, starts = _submap_starts(labels)
    poses_all = dead_reckon(frames, start_pose)
    origins = poses_all[starts]
    rng = np.random.default_rng(cfg.seed)
    ends = np.concatenate([starts[1:], [len(frames)]])
    clouds: list[np.ndarray] = []
    for k, (a, b) in enumerate(zip(starts, ends, strict=True)):
        pts = []
        for i in range(a, b):
            p = scan_points(frames[i], cfg.min_range_m, cfg.max_point_range_m)
            if p.size:
                pts.append(transform_points(relative(origins[k], poses_all[i]), p))
        cloud = np.concatenate(pts, axis=0) if pts else np.zeros((0, 2))
        if cloud.shape[0] > cfg.max_points_per_submap:
            cloud = cloud[rng.choice(cloud.shape[0], cfg.max_points_per_submap, replace=False)]
        clouds.append(cloud)
    rel = relative(origins[:-1], origins[1:])
    conf = SubmapConfiguration(
        version=0,
        submap_ids=submap_ids,
        poses=origins,
        rel=rel,
        rel_cov=synthetic_covariance(rel, cfg),
        method="odometry",
    )
    return conf, clouds


def ground_truth_origins(frames: Sequence[Frame], labels: Sequence[Label]) -> np.ndarray:
    """Reference submap origins (n, 3): gt_pose at each submap's first frame (evaluation only)."""
    _, starts = _submap_starts(labels)
    out = []
    for i in starts:
        gt = frames[i].gt_pose
        if gt is None:
            raise LcaiError(f"frames[{i}].gt_pose is None; evaluation needs ground-truth poses")
        out.append(np.asarray(gt, dtype=float))
    return np.array(out)


def with_loops(conf: SubmapConfiguration, loops: np.ndarray) -> SubmapConfiguration:
    """A copy of `conf` with loop pairs (m, 2) of submap ids."""
    from dataclasses import replace

    return replace(conf, loops=np.asarray(loops, dtype=np.int64).reshape(-1, 2))


def submap_paths(
    frames: Sequence[Frame], labels: Sequence[Label], start_pose: np.ndarray | None = None
) -> list[np.ndarray]:
    """Dead-reckoned vehicle positions of each submap's frames in the submap's local frame: n arrays
    (k_s, 2) metres, submap order as `build_configuration` (for the on-road term, `road.py`)."""
    if len(frames) != len(labels):
        raise LcaiError(f"labels: {len(labels)} labels for {len(frames)} frames; pass one label per frame")
    _, starts = _submap_starts(labels)
    poses_all = dead_reckon(frames, start_pose)
    ends = np.concatenate([starts[1:], [len(frames)]])
    return [relative(poses_all[a], poses_all[a:b])[:, :2] for a, b in zip(starts, ends, strict=True)]
