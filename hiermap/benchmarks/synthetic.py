"""Seeded synthetic laser data for tests and benchmarks: a ray-cast corridor loop with clutter.

The world is a rectangular ring corridor (outer and inner walls) with random boxes on the walls, so
places along the loop look different; the vehicle drives the loop's centre line `n_laps` times, so
later laps revisit earlier places in the same direction. Frames carry odometry increments in the
previous body frame and the ground-truth pose (evaluation only).
"""

from __future__ import annotations

import numpy as np

from hiermap.types import Frame


def ring_world(rng: np.random.Generator, length_m: float = 60.0, width_m: float = 40.0,
               corridor_m: float = 6.0, n_boxes: int = 60) -> np.ndarray:
    """(n, 4) wall segments (x0, y0, x1, y1) in metres: ring corridor plus boxes on its walls."""
    def rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float, float, float]]:
        return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]

    segs = rect(0, 0, length_m, width_m)
    segs += rect(corridor_m, corridor_m, length_m - corridor_m, width_m - corridor_m)
    for _ in range(n_boxes):
        s = rng.uniform(0.4, 1.5, size=2)
        side = rng.integers(4)
        u = rng.uniform(0.05, 0.95)
        inner = rng.random() < 0.5
        off = corridor_m if inner else 0.0
        if side == 0:
            cx, cy = u * length_m, (off + s[1] / 2) if not inner else off - s[1] / 2
        elif side == 1:
            cx, cy = (length_m - off - s[0] / 2) if not inner else length_m - off + s[0] / 2, u * width_m
        elif side == 2:
            cx, cy = u * length_m, (width_m - off - s[1] / 2) if not inner else width_m - off + s[1] / 2
        else:
            cx, cy = (off + s[0] / 2) if not inner else off - s[0] / 2, u * width_m
        segs += rect(cx - s[0] / 2, cy - s[1] / 2, cx + s[0] / 2, cy + s[1] / 2)
    return np.asarray(segs, dtype=np.float64)


def raycast(pose: np.ndarray, segments: np.ndarray, angles_rad: np.ndarray, max_range_m: float) -> np.ndarray:
    """(n_beams,) ranges from `pose` (x, y, theta) along body-frame `angles_rad` against (n, 4) segments."""
    th = pose[2] + angles_rad
    d = np.stack([np.cos(th), np.sin(th)], axis=1)  # (b, 2)
    a, e = segments[:, :2], segments[:, 2:] - segments[:, :2]  # (s, 2)
    ap = a - pose[:2]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (b, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[None, :, 0] * e[None, :, 1] - ap[None, :, 1] * e[None, :, 0]) / den
        u = (ap[None, :, 0] * d[:, None, 1] - ap[None, :, 1] * d[:, None, 0]) / den
    hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    t = np.where(hit, t, np.inf)
    return np.minimum(t.min(axis=1), max_range_m)


def loop_path(length_m: float, width_m: float, corridor_m: float, step_m: float, n_laps: int) -> np.ndarray:
    """(n, 3) poses every `step_m` along the ring corridor's centre line, counter-clockwise."""
    h = corridor_m / 2
    corners = np.array([[h, h], [length_m - h, h], [length_m - h, width_m - h], [h, width_m - h], [h, h]])
    seg_len = np.hypot(*np.diff(corners, axis=0).T)
    per_lap = seg_len.sum()
    s = np.arange(0.0, per_lap * n_laps, step_m)
    sl = s % per_lap
    k = np.minimum(np.searchsorted(np.cumsum(seg_len), sl, side="right"), 3)
    start = np.concatenate([[0.0], np.cumsum(seg_len)])[k]
    dirv = np.diff(corners, axis=0)[k] / seg_len[k][:, None]
    xy = corners[k] + dirv * (sl - start)[:, None]
    return np.column_stack([xy, np.arctan2(dirv[:, 1], dirv[:, 0])])


def loop_frames(n_laps: int = 2, step_m: float = 1.0, n_beams: int = 361, seed: int = 0,
                range_noise_m: float = 0.02, odom_noise: float = 0.01, max_range_m: float = 30.0,
                length_m: float = 60.0, width_m: float = 40.0) -> list[Frame]:
    """Frames of `n_laps` laps of the seeded ring world (180° scanner, `n_beams` beams)."""
    rng = np.random.default_rng(seed)
    corridor = 6.0
    segs = ring_world(rng, length_m, width_m, corridor)
    poses = loop_path(length_m, width_m, corridor, step_m, n_laps)
    angles = np.linspace(-np.pi / 2, np.pi / 2, n_beams)
    frames = []
    prev = poses[0]
    for i, pose in enumerate(poses):
        c, s = np.cos(prev[2]), np.sin(prev[2])
        dx, dy = pose[0] - prev[0], pose[1] - prev[1]
        dth = np.arctan2(np.sin(pose[2] - prev[2]), np.cos(pose[2] - prev[2]))
        delta = np.array([c * dx + s * dy, -s * dx + c * dy, dth]) if i else np.zeros(3)
        if i:
            delta = delta + odom_noise * rng.standard_normal(3) * np.array([1.0, 1.0, 0.2])
        z = raycast(pose, segs, angles, max_range_m) + range_noise_m * rng.standard_normal(n_beams)
        frames.append(Frame(seq=i, stamp_s=0.1 * i, ranges_m=np.clip(z, 0, max_range_m).astype(np.float32),
                            angle_min_rad=-np.pi / 2, angle_increment_rad=np.pi / (n_beams - 1),
                            max_range_m=max_range_m, odom_delta=delta, gt_pose=pose.copy()))
        prev = pose
    return frames


def random_frames(n: int, n_beams: int = 361, seed: int = 0, submap_len: int = 20) -> list[Frame]:
    """`n` cheap random-walk frames (no ray casting) for timing; appearance jumps every `submap_len`."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(1, 20, n_beams)
    frames = []
    for i in range(n):
        if i % submap_len == 0:
            base = rng.uniform(1, 20, n_beams)
        z = base + 0.1 * rng.standard_normal(n_beams)
        frames.append(Frame(seq=i, stamp_s=0.1 * i, ranges_m=z.astype(np.float32), angle_min_rad=-np.pi / 2,
                            angle_increment_rad=np.pi / (n_beams - 1), max_range_m=30.0,
                            odom_delta=np.array([0.5, 0.0, 0.0]) if i else np.zeros(3)))
    return frames
