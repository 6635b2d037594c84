"""A small seeded synthetic world for LCAI tests and benchmarks (not the project simulator).

City blocks (axis-aligned rectangles) separated by streets; a vehicle drives a closed loop along
the street centre lines with a 2D scanner (ray cast against the block outlines) and drifting
odometry (scale error, heading bias, noise). The top-view image shows the blocks dark on light
ground, georeferenced per `hiermap.types.GeoImage`. Labels cut the trajectory into submaps of a
fixed travelled length (a stand-in for `hiermap.segmentation.Segmenter`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict

from hiermap.se2 import compose, relative, wrap_angle
from hiermap.types import Frame, GeoImage, Label


class SyntheticWorldConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    blocks: tuple[int, int] = (3, 3)
    block_m: float = 24.0
    street_m: float = 10.0
    step_m: float = 0.6
    n_beams: int = 181
    max_range_m: float = 30.0
    range_noise_m: float = 0.03
    odom_scale_error: float = 0.02
    odom_heading_bias_rad_per_m: float = 0.0006
    odom_noise_xy_m: float = 0.01
    odom_noise_theta_rad: float = 0.003
    m_per_px: float = 0.5
    laps: int = 1
    seed: int = 0


@dataclass
class SyntheticWorld:
    frames: list[Frame]
    image: GeoImage
    rects: np.ndarray  # (b, 4) x0, y0, x1, y1 metres


def _rects(cfg: SyntheticWorldConfig) -> np.ndarray:
    out = []
    pitch = cfg.block_m + cfg.street_m
    rng = np.random.default_rng(cfg.seed + 7)
    for i in range(cfg.blocks[0]):
        for j in range(cfg.blocks[1]):
            x0, y0 = cfg.street_m + i * pitch, cfg.street_m + j * pitch
            # irregular blocks: split some into two buildings so the image has corners to lock on
            if rng.random() < 0.5:
                cut = cfg.block_m * rng.uniform(0.35, 0.65)
                out.append((x0, y0, x0 + cut - 1.5, y0 + cfg.block_m))
                out.append((x0 + cut + 1.5, y0, x0 + cfg.block_m, y0 + cfg.block_m * rng.uniform(0.6, 1.0)))
            else:
                out.append((x0, y0, x0 + cfg.block_m, y0 + cfg.block_m * rng.uniform(0.7, 1.0)))
    return np.array(out)


def _path(cfg: SyntheticWorldConfig) -> np.ndarray:
    """Closed loop along streets: outer ring then the middle street, resampled at step_m -> (k, 3)."""
    pitch = cfg.block_m + cfg.street_m
    c = cfg.street_m / 2.0
    X = c + pitch * cfg.blocks[0]
    Y = c + pitch * cfg.blocks[1]
    mx = c + pitch * (cfg.blocks[0] // 2)
    way = [(c, c), (X, c), (X, Y), (mx, Y), (mx, c + pitch), (c, c + pitch), (c, c)]
    way = np.array(way * cfg.laps)
    pts = []
    for a, b in zip(way[:-1], way[1:], strict=True):
        L = np.hypot(*(b - a))
        k = max(1, int(L / cfg.step_m))
        t = np.arange(k) / k
        pts.append(a + t[:, None] * (b - a))
    xy = np.concatenate(pts + [way[-1:]], axis=0)
    kern = np.ones(7) / 7.0
    sm = np.stack([np.convolve(np.pad(xy[:, d], 3, mode="edge"), kern, "valid") for d in range(2)], 1)
    d = np.gradient(sm, axis=0)
    th = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return np.column_stack([sm, wrap_angle(th)])


def _raycast(pose: np.ndarray, segs: np.ndarray, ang: np.ndarray, max_r: float) -> np.ndarray:
    dirs = np.stack([np.cos(pose[2] + ang), np.sin(pose[2] + ang)], 1)  # (B, 2)
    p, q = segs[:, :2], segs[:, 2:]  # (S, 2)
    e = q - p
    w = p - pose[:2]
    den = dirs[:, None, 0] * e[None, :, 1] - dirs[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / den
        u = (w[None, :, 0] * dirs[:, None, 1] - w[None, :, 1] * dirs[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf).min(axis=1)
    return np.where(np.isfinite(t) & (t < max_r), t, max_r)


def make_world(cfg: SyntheticWorldConfig | None = None) -> SyntheticWorld:
    """Frames (gt_pose + drifting odom_delta + scans) and the block image of one synthetic world."""
    cfg = cfg or SyntheticWorldConfig()
    rng = np.random.default_rng(cfg.seed)
    rects = _rects(cfg)
    segs = np.concatenate(
        [
            np.column_stack([rects[:, 0], rects[:, 1], rects[:, 2], rects[:, 1]]),
            np.column_stack([rects[:, 2], rects[:, 1], rects[:, 2], rects[:, 3]]),
            np.column_stack([rects[:, 2], rects[:, 3], rects[:, 0], rects[:, 3]]),
            np.column_stack([rects[:, 0], rects[:, 3], rects[:, 0], rects[:, 1]]),
        ]
    )
    gt = _path(cfg)
    ang = np.linspace(-np.pi / 2, np.pi / 2, cfg.n_beams)
    frames = []
    for k, pose in enumerate(gt):
        if k == 0:
            delta = np.zeros(3)
        else:
            true = relative(gt[k - 1], pose)
            dist = float(np.hypot(true[0], true[1]))
            delta = true * np.array([1 + cfg.odom_scale_error, 1 + cfg.odom_scale_error, 1.0])
            delta[2] += cfg.odom_heading_bias_rad_per_m * dist
            delta += rng.normal(0, [cfg.odom_noise_xy_m, cfg.odom_noise_xy_m, cfg.odom_noise_theta_rad])
        r = _raycast(pose, segs, ang, cfg.max_range_m)
        hit = r < cfg.max_range_m
        r = np.where(hit, r + rng.normal(0, cfg.range_noise_m, r.shape), r)
        frames.append(
            Frame(
                seq=k,
                stamp_s=0.1 * k,
                ranges_m=r.astype(np.float32),
                angle_min_rad=float(ang[0]),
                angle_increment_rad=float(ang[1] - ang[0]),
                max_range_m=cfg.max_range_m,
                odom_delta=delta,
                gt_pose=pose.copy(),
            )
        )
    image = render_blocks(rects, cfg.m_per_px, margin_m=cfg.street_m, seed=cfg.seed)
    return SyntheticWorld(frames, image, rects)


def render_blocks(rects: np.ndarray, m_per_px: float, margin_m: float = 10.0, seed: int = 0) -> GeoImage:
    """Top view of the blocks: dark buildings (≈60) on light ground (≈190) with mild noise."""
    lo = rects[:, :2].min(0) - margin_m
    hi = rects[:, 2:].max(0) + margin_m
    w = int(np.ceil((hi[0] - lo[0]) / m_per_px)) + 1
    h = int(np.ceil((hi[1] - lo[1]) / m_per_px)) + 1
    origin = np.array([lo[0], hi[1]])
    img = np.full((h, w), 190.0, np.float32)
    for x0, y0, x1, y1 in rects:
        c0, c1 = int(round((x0 - origin[0]) / m_per_px)), int(round((x1 - origin[0]) / m_per_px))
        r0, r1 = int(round((origin[1] - y1) / m_per_px)), int(round((origin[1] - y0) / m_per_px))
        img[r0 : r1 + 1, c0 : c1 + 1] = 60.0
    img += np.random.default_rng(seed).normal(0, 6.0, img.shape).astype(np.float32)
    return GeoImage(
        np.clip(img, 0, 255).astype(np.uint8), origin, float(m_per_px), 0.0, source="synthetic-blocks"
    )


def label_by_distance(frames: Sequence[Frame], submap_length_m: float = 20.0) -> list[Label]:
    """Labels with a new submap every `submap_length_m` of odometry travel (one node per submap)."""
    labels = []
    pose = np.zeros(3)
    travelled = since = 0.0
    sid = 0
    for k, fr in enumerate(frames):
        d = np.asarray(fr.odom_delta, dtype=float)
        if k > 0:
            pose = compose(pose, d)
            step = float(np.hypot(d[0], d[1]))
            travelled += step
            since += step
        shift = k == 0 or since >= submap_length_m
        if shift and k > 0:
            sid += 1
            since = 0.0
        labels.append(
            Label(
                seq=fr.seq,
                submap_id=sid,
                node_id=sid,
                submap_shift=shift,
                node_shift=shift,
                shift_reason="start" if k == 0 else ("node" if shift else ""),
                delta_app=0.0,
                delta_heading_rad=0.0,
                travelled_m=travelled,
                odom_pose=pose.copy(),
            )
        )
    return labels
