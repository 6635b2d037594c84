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


# A full-circle scanner in an asymmetric Manhattan room (the sensor off centre, a pillar), so the
# centroid of the scan points is well away from the sensor and the 90° turns are distinguishable.
N360 = 360
ANG360 = -np.pi + 2 * np.pi / N360 * np.arange(N360)
ROOM = np.array([[-3, -2, 9, -2], [9, -2, 9, 4], [9, 4, -3, 4], [-3, 4, -3, -2],
                 [5, 0, 6, 0], [6, 0, 6, 1], [6, 1, 5, 1], [5, 1, 5, 0]], float)


def _frame360(z: np.ndarray) -> Frame:
    return Frame(0, 0.0, z.astype(np.float32), -np.pi, 2 * np.pi / N360, 30.0, np.zeros(3))


def _aligned(resolve: str, heading_deg: float, seed: int, ref_first: bool = False) -> np.ndarray:
    """Aligned ranges of the room seen at `heading_deg` (seeded range noise); with `ref_first` the
    aligner first sees the scan at 0° (the common viewpoint of the "profile" rule)."""
    rng = np.random.default_rng(seed)
    al = ViewpointAligner(AlignmentConfig(enabled=True, align_x=False, resolve=resolve))
    if ref_first:
        z0 = raycast(np.array([0.0, 0.0, 0.0]), ROOM, ANG360, 30.0)
        al.align(z0, _frame360(z0))
    z = raycast(np.array([0.0, 0.0, np.deg2rad(heading_deg)]), ROOM, ANG360, 30.0)
    z = z + 0.005 * rng.standard_normal(N360)
    return al.align(z, _frame360(z))


def _circular_err(a: np.ndarray, b: np.ndarray) -> float:
    """Median |a − b| after the best circular shift of ≤ 3 beams (the Hough angle is quantised to 5°)."""
    return min(float(np.median(np.abs(np.roll(a, s) - b))) for s in range(-3, 4))


@pytest.mark.parametrize("resolve", ["moment", "profile"])
@pytest.mark.parametrize("turn_deg", [180.0, 205.0, 90.0, 115.0, 270.0])
def test_a_turned_scan_aligns_back_onto_the_same_orientation(resolve: str, turn_deg: float) -> None:
    """The same place seen θ, θ + 90°, θ + 180° or θ + 270° apart aligns onto one orientation."""
    ref = _aligned(resolve, 25.0, seed=1, ref_first=True)
    got = _aligned(resolve, 25.0 + turn_deg, seed=2, ref_first=True)
    assert _circular_err(got, ref) < 0.05


def test_smaller_turn_is_ambiguous_mod_180_the_defect() -> None:
    """The first rule ("smaller", mod 180°) leaves a scan turned by 180° upside down: the defect the
    quarter-turn rules fix (so the test above can fail)."""
    ref = _aligned("smaller", 25.0, seed=1)
    got = _aligned("smaller", 205.0, seed=2)
    assert _circular_err(got, ref) > 0.5
    flipped = np.roll(got, N360 // 2)  # turned by 180° it matches
    assert _circular_err(flipped, ref) < 0.05


def test_candidate_turns_and_moment_turn() -> None:
    from hiermap.alignment import candidate_turns, moment_turn, rotate

    turns = candidate_turns(np.deg2rad(30.0))
    np.testing.assert_allclose(np.sort(np.rad2deg(turns)), [-120.0, -30.0, 60.0, 150.0], atol=1e-9)
    pts = np.array([[0.0, 5.0], [1.0, 5.0], [-1.0, 5.0]])  # centroid along +y
    t = moment_turn(pts, candidate_turns(0.0))
    assert t == pytest.approx(-np.pi / 2)
    c = rotate(pts, t).mean(axis=0)
    assert c[0] == pytest.approx(5.0) and c[1] == pytest.approx(0.0, abs=1e-12)


def test_nearest_turns_at_most_45_degrees_and_keeps_the_field_of_view() -> None:
    """"nearest" snaps the walls onto the axes with the least turn: a 180° scan facing a wall (the
    dominant line across the heading, where "smaller" turns ~90° and loses half the beams) stays
    put; scans 20° apart in a corridor align alike."""
    walls = np.array([[-20, 3, 6, 3], [-20, -3, 6, -3], [6, -3, 6, 3]], float)  # corridor, end wall 6 m
    wide = np.array([[4, -12, 4, 12]], float)  # one long wall across the heading, 4 m ahead
    rng = np.random.default_rng(4)
    for heading_deg in (-30.0, -10.0, 0.0, 15.0, 40.0):
        z = raycast(np.array([0.0, 0.0, np.deg2rad(heading_deg)]), wide, ANG, 30.0)
        z = z + 0.005 * rng.standard_normal(N)
        pts = np.column_stack([z * np.cos(ANG), z * np.sin(ANG)])[z < 30.0]
        near = ViewpointAligner(AlignmentConfig(enabled=True, resolve="nearest")).turn(pts, _frame(z), N)
        small = ViewpointAligner(AlignmentConfig(enabled=True, resolve="smaller")).turn(pts, _frame(z), N)
        assert abs(near) <= np.deg2rad(45.0 + 2.5)
        assert abs(small) >= np.deg2rad(45.0)  # the line across the heading is turned onto x
    out = []
    for heading_deg in (0.0, 20.0):
        z = raycast(np.array([0.0, 0.0, np.deg2rad(heading_deg)]), walls, ANG, 30.0)
        al = ViewpointAligner(AlignmentConfig(enabled=True, resolve="nearest", align_x=False))
        out.append(al.align(z, _frame(z)))
    inner = slice(40, 140)
    assert np.median(np.abs(out[1][inner] - out[0][inner])) < 0.1
