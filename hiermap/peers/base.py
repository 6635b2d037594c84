"""Shared plumbing of the peer loop-closure methods (method.md §7 "Peers").

Every peer runs *online* over a frame sequence: at query frame t it may only match frames whose
travelled distance back from t exceeds the exclusion window (default 10 m, the same window as the
protocol's candidates). A peer knows only what the method knows: scans and odometry, so the window
is measured on the odometric travelled distance (`hiermap.eval.groundtruth.odometry_travelled_m`).
Each peer names one frame per query (−1 when it has no candidate) with a confidence, higher = more
sure, and reports its own wall-clock cost per frame.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hiermap.errors import InputError
from hiermap.eval.groundtruth import n_candidates, odometry_travelled_m
from hiermap.types import Frame


class PeerConfig(BaseModel):
    """Settings every peer shares."""

    model_config = ConfigDict(extra="forbid")
    exclusion_m: float = Field(10.0, ge=0.0, description="only match frames > this much travel back")


@dataclass(frozen=True)
class PeerResult:
    """best_frame: (n,) int64 frame index named at each query (−1 none); score: (n,) confidence."""

    name: str
    best_frame: np.ndarray
    score: np.ndarray
    ms_per_frame: float


def valid_mask(frame: Frame) -> np.ndarray:
    """(d,) bool: beams with a real return (finite, > 0, below the scanner's max range)."""
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    return np.isfinite(r) & (r > 0.0) & (r < frame.max_range_m)


def scan_points(frame: Frame) -> np.ndarray:
    """(m, 2) body-frame points (x forward, y left) of the valid beams, metres."""
    r = np.asarray(frame.ranges_m, dtype=np.float64)
    ok = valid_mask(frame)
    a = frame.angle_min_rad + frame.angle_increment_rad * np.arange(len(r))
    return np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])])


def candidate_counts(frames: Sequence[Frame], exclusion_m: float) -> np.ndarray:
    """(n,) k_t: frames 0..k_t−1 are the peer's candidates at t (odometric exclusion window)."""
    if len(frames) == 0:
        raise InputError("a peer needs at least one frame, got an empty sequence")
    return n_candidates(odometry_travelled_m(frames), exclusion_m)


class Timer:
    """Wall-clock stopwatch: `with Timer() as t: ...; t.ms`."""

    def __enter__(self) -> Timer:
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.ms = (time.perf_counter() - self._t0) * 1e3
