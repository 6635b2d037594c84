"""Map hierarchy building (thesis §3.3): submap segmentation, fixed-length topological nodes, metric layer.

* Submap shift (§3.3.1, eq 3.6–3.7) when the heading change over the last `heading_window_m` of travel
  exceeds `heading_threshold_rad`, or the wavelet appearance change δ_app of consecutive frames exceeds
  `appearance_threshold_m`, and the current submap is at least `min_submap_frames` frames and
  `min_submap_m` metres long (Decision in method.md §1: slow turns and noisy δ_app).
* Nodes (§3.3.2): fixed travelled length `node_length_m`; ids global and sequential; a new submap
  always starts a new node.
* Metric layer (§3.3.3): dead-reckoned `odom_pose`; `SubmapClouds` keeps each submap's points in its
  local frame whose origin is the pose at the submap's first frame (§4.5.2).

Bad frames raise `FrameRejected` and leave the segmenter untouched (docs/method-impl.md, bad input).
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hiermap.errors import InputError
from hiermap.se2 import compose_one, relative, transform_points, wrap_angle
from hiermap.types import Frame, Label
from hiermap.wavelet import appearance_change, clean_ranges, wavelet_signature

log = logging.getLogger(__name__)


class FrameRejected(InputError):
    """A frame that a stage refuses (duplicate/out-of-order seq, beam count change, non-finite odometry).

    The stage's state is unchanged; the caller may drop the frame and go on with the next one.
    """

    def __init__(self, seq: int, reason: str) -> None:
        super().__init__(f"frame seq={seq} rejected: {reason}")
        self.seq = seq
        self.reason = reason


class SegmentationConfig(BaseModel):
    """Thresholds of §3.3 in metres and radians (defaults: thesis-like granularity, tuned on Intel)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    heading_threshold_rad: float = Field(0.9, gt=0, description="heading change over the window")
    heading_window_m: float = Field(3.0, gt=0, description="travel window for the heading change")
    appearance_threshold_m: float = Field(1.0, gt=0, description="δ_app, RMS metres per beam")
    wavelet_level: int = Field(3, ge=1)
    min_submap_frames: int = Field(5, ge=1)
    min_submap_m: float = Field(8.0, ge=0)
    node_length_m: float = Field(10.0, gt=0, description="φ_node")
    max_step_m: float = Field(50.0, gt=0, description="larger odometry steps are rejected")


def check_frame(frame: Frame, last_seq: int | None, n_beams: int | None) -> None:
    """Raise FrameRejected when `frame` cannot be processed after `last_seq` with `n_beams` beams."""
    seq = int(frame.seq)
    if last_seq is not None and seq <= last_seq:
        raise FrameRejected(seq, f"seq {seq} <= last accepted seq {last_seq} (duplicate or out of order)")
    z = np.asarray(frame.ranges_m)
    if z.ndim != 1 or z.shape[0] < 2:
        raise FrameRejected(seq, f"ranges_m must be a 1-D array of >= 2 beams, got shape {z.shape}")
    if n_beams is not None and z.shape[0] != n_beams:
        raise FrameRejected(
            seq, f"n_beams changed from {n_beams} to {z.shape[0]}; a stream has one scanner: start a new run",
        )
    if not (np.isfinite(frame.max_range_m) and frame.max_range_m > 0):
        raise FrameRejected(seq, f"max_range_m={frame.max_range_m} must be finite and > 0")
    d = np.asarray(frame.odom_delta, dtype=np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)):
        raise FrameRejected(seq, f"odom_delta={frame.odom_delta!r} must be 3 finite numbers (dx, dy, dtheta)")


def check_motion(frame: Frame, first: bool, max_step_m: float) -> tuple[np.ndarray, float]:
    """The odometry step the segmenter applies to `frame`, (3,) (dx m, dy m, dθ rad), and its length
    in m: zero for the first frame of a stream. Raises FrameRejected when it is longer than
    `max_step_m`. With `check_frame`, every reason the segmenter refuses a frame (the eigenspace stage
    asks before it projects a frame ahead of its label)."""
    delta = np.zeros(3) if first else np.asarray(frame.odom_delta, dtype=np.float64)
    step_m = float(np.hypot(delta[0], delta[1]))
    if step_m > max_step_m:
        raise FrameRejected(frame.seq, f"odometry step {step_m:.1f} m > max_step_m={max_step_m}")
    return delta, step_m


class Segmenter:
    """Labels each frame with its submap and node (one object, one `step`)."""

    def __init__(self, cfg: SegmentationConfig = SegmentationConfig()) -> None:
        self.cfg = cfg
        self._last_seq: int | None = None
        self._n_beams: int | None = None
        self._pose = np.zeros(3)
        self._heading_rad = 0.0  # unwrapped dead-reckoned heading θ_t
        self._travel_m = 0.0
        self._sig: np.ndarray | None = None
        self._submap = -1
        self._node = -1
        self._submap_start_m = 0.0
        self._submap_frames = 0
        self._node_start_m = 0.0
        self._window: deque[tuple[float, float]] = deque()  # (travel_m, heading_rad) in this submap
        self.n_cleaned_beams = 0

    def step(self, frame: Frame) -> Label:
        """Label one frame; raises FrameRejected (state untouched) on a bad frame."""
        check_frame(frame, self._last_seq, self._n_beams)
        cfg = self.cfg
        delta, step_m = check_motion(frame, self._last_seq is None, cfg.max_step_m)
        z, n_bad = clean_ranges(frame.ranges_m, frame.max_range_m)
        sig = wavelet_signature(z, cfg.wavelet_level)
        # --- all checks passed: commit state ---
        first = self._last_seq is None
        self._last_seq, self._n_beams = int(frame.seq), z.shape[0]
        self.n_cleaned_beams += n_bad
        dth = float(wrap_angle(delta[2]))
        self._pose = compose_one(self._pose, delta)
        self._heading_rad += dth
        self._travel_m += step_m
        d_app = 0.0 if self._sig is None else appearance_change(self._sig, sig, z.shape[0])
        self._sig = sig
        self._window.append((self._travel_m, self._heading_rad))
        while len(self._window) > 1 and self._travel_m - self._window[1][0] >= cfg.heading_window_m:
            self._window.popleft()
        d_head = max(abs(self._heading_rad - h) for _, h in self._window)
        reason = ""
        if first:
            reason = "start"
        elif (self._submap_frames >= cfg.min_submap_frames
              and self._travel_m - self._submap_start_m >= cfg.min_submap_m):
            if d_head > cfg.heading_threshold_rad:
                reason = "heading"
            elif d_app > cfg.appearance_threshold_m:
                reason = "appearance"
        submap_shift = reason != ""
        if submap_shift:
            self._submap += 1
            self._submap_start_m, self._submap_frames = self._travel_m, 0
            self._window.clear()
            self._window.append((self._travel_m, self._heading_rad))
        node_shift = submap_shift or self._travel_m - self._node_start_m >= cfg.node_length_m
        if node_shift:
            self._node += 1
            self._node_start_m = self._travel_m
            reason = reason or "node"
        self._submap_frames += 1
        return Label(seq=int(frame.seq), submap_id=self._submap, node_id=self._node,
                     submap_shift=submap_shift, node_shift=node_shift, shift_reason=reason, delta_app=d_app,
                     delta_heading_rad=d_head,
                     travelled_m=self._travel_m, odom_pose=self._pose.copy())


def scan_points_body(frame: Frame) -> np.ndarray:
    """(n, 2) float64 points (x forward, y left, metres) of the valid beams (0 < r < max_range_m)."""
    z = np.asarray(frame.ranges_m, dtype=np.float64)
    ang = frame.angle_min_rad + frame.angle_increment_rad * np.arange(z.shape[0])
    ok = np.isfinite(z) & (z > 0.0) & (z < frame.max_range_m)
    return np.column_stack([z[ok] * np.cos(ang[ok]), z[ok] * np.sin(ang[ok])])


class SubmapClouds:
    """Metric layer: per-submap point clouds in the submap's local frame (origin = pose at its start).

    `add(frame, label)` after each segmentation step; `points(submap_id)` -> (n, 2) metres;
    `origin(submap_id)` -> (3,) odometry pose of the submap's first frame. Keeps at most
    `max_points_per_submap` points per submap (uniform decimation of the oldest when over).
    """

    def __init__(self, max_points_per_submap: int = 200_000) -> None:
        self.max_points = max_points_per_submap
        self._origins: dict[int, np.ndarray] = {}
        self._chunks: dict[int, list[np.ndarray]] = {}

    def add(self, frame: Frame, label: Label) -> None:
        sid = label.submap_id
        if sid not in self._origins:
            self._origins[sid] = label.odom_pose.copy()
            self._chunks[sid] = []
        T = relative(self._origins[sid], label.odom_pose)
        self._chunks[sid].append(transform_points(T, scan_points_body(frame)))
        if sum(c.shape[0] for c in self._chunks[sid]) > self.max_points:
            merged = np.concatenate(self._chunks[sid])
            self._chunks[sid] = [merged[::2]]

    def submap_ids(self) -> list[int]:
        return sorted(self._origins)

    def origin(self, submap_id: int) -> np.ndarray:
        return self._origins[submap_id].copy()

    def points(self, submap_id: int) -> np.ndarray:
        chunks = self._chunks.get(submap_id, [])
        return np.concatenate(chunks) if chunks else np.zeros((0, 2))
