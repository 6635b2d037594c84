"""Viewpoint alignment (thesis §3.6.9): Hough heading, beam re-sampling, rotation invariance."""

from __future__ import annotations

import numpy as np
import pytest

from hiermap.alignment import AlignmentConfig, ViewpointAligner, hough_heading, resample_beams
from hiermap.benchmarks.synthetic import raycast
from hiermap.eigenspace import Eigenspace, EigenspaceConfig
from hiermap.types import Frame

N = 181
ANG = np.linspace(-np.pi / 2, np.pi / 2, N)


@pytest.mark.parametrize("deg", [0.0, 20.0, -35.0, 60.0])
def test_hough_heading_of_a_line(deg: float) -> None:
    rng = np.random.default_rng(0)
    a = np.deg2rad(deg)
    t = rng.uniform(-5, 5, 300)
    pts = np.column_stack([t * np.cos(a), t * np.sin(a)]) + np.array([0.3, 2.0])
    pts += 0.01 * rng.standard_normal((300, 2))
    assert abs(hough_heading(pts, 5.0, 0.4) - a) <= np.deg2rad(2.5) + 1e-9


def test_resample_round_trip() -> None:
    z = 3.0 + np.sin(3 * ANG)
    pts = np.column_stack([z * np.cos(ANG), z * np.sin(ANG)])
    back = resample_beams(pts, -np.pi / 2, np.pi / (N - 1), N, 30.0)
    np.testing.assert_allclose(back, z, atol=1e-9)
    assert np.all(resample_beams(np.zeros((0, 2)), -1.0, 0.1, 5, 30.0) == 30.0)


def _frame(z: np.ndarray, seq: int = 0) -> Frame:
    return Frame(seq, 0.0, z.astype(np.float32), -np.pi / 2, np.pi / (N - 1), 30.0, np.zeros(3))


def test_alignment_undoes_a_heading_change() -> None:
    walls = np.array([[-20, 3, 40, 3], [-20, -3, 40, -3], [10, -3, 10, -1.5], [18, 3, 18, 1.0]], float)
    z0 = raycast(np.array([0.0, 0.0, 0.0]), walls, ANG, 30.0)
    z1 = raycast(np.array([0.0, 0.0, np.deg2rad(25)]), walls, ANG, 30.0)
    al = ViewpointAligner(AlignmentConfig(enabled=True, align_x=False))
    a0, a1 = al.align(z0, _frame(z0)), al.align(z1, _frame(z1))
    inner = slice(40, 140)  # beams still in view after a 25° turn
    assert np.median(np.abs(a1[inner] - a0[inner])) < 0.1 < np.median(np.abs(z1[inner] - z0[inner]))


def test_alignment_switch_in_eigenspace() -> None:
    z = 4.0 + np.cos(ANG)
    on = Eigenspace(EigenspaceConfig(feature="ranges"), AlignmentConfig(enabled=True))
    off = Eigenspace(EigenspaceConfig(feature="ranges"), AlignmentConfig(enabled=False))
    np.testing.assert_array_equal(off.preprocess(_frame(z)), z.astype(np.float32))
    assert on.preprocess(_frame(z)).shape == (N,)
