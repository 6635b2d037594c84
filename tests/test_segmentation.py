"""Segmentation (thesis §3.3): shift detection, node ids, dead reckoning, metric layer, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from hiermap.segmentation import FrameRejected, SegmentationConfig, Segmenter, SubmapClouds, scan_points_body
from hiermap.types import Frame
from hiermap.wavelet import clean_ranges, wavelet_signature

D = 181


def frame(seq: int, z: np.ndarray | None = None, delta: tuple[float, float, float] = (1.0, 0.0, 0.0),
          n: int = D) -> Frame:
    if z is None:
        z = np.full(n, 5.0)
    return Frame(seq=seq, stamp_s=0.1 * seq, ranges_m=np.asarray(z, np.float32), angle_min_rad=-np.pi / 2,
                 angle_increment_rad=np.pi / (n - 1), max_range_m=30.0, odom_delta=np.asarray(delta, float))


def corridor(rng: np.random.Generator, width: float) -> np.ndarray:
    return width + 0.02 * rng.standard_normal(D)


def test_heading_shift_after_a_slow_turn_and_min_length() -> None:
    seg = Segmenter(SegmentationConfig(heading_threshold_rad=0.8, heading_window_m=4.0, min_submap_m=5.0,
                                       appearance_threshold_m=100.0))
    labels = [seg.step(frame(i)) for i in range(20)]
    # a slow 90° turn: 0.3 rad per metre, each step far below the threshold
    labels += [seg.step(frame(20 + i, delta=(1.0, 0.0, 0.3))) for i in range(6)]
    reasons = [lb.shift_reason for lb in labels]
    assert reasons[0] == "start"
    assert "heading" in reasons[20:]
    assert reasons.count("heading") == 1  # window reset after the shift: the same turn cuts once
    first = reasons.index("heading")
    assert labels[first].delta_heading_rad > 0.8
    # no shift while the submap is shorter than min_submap_m, whatever the heading does
    seg2 = Segmenter(SegmentationConfig(heading_threshold_rad=0.1, min_submap_m=5.0, min_submap_frames=1))
    lab2 = [seg2.step(frame(i, delta=(1.0, 0.0, 0.5))) for i in range(12)]
    shifts = [i for i, lb in enumerate(lab2) if lb.submap_shift and i > 0]
    assert shifts and all(b - a >= 5 for a, b in zip([0, *shifts], shifts, strict=False))


def test_appearance_shift_from_wavelet_change() -> None:
    rng = np.random.default_rng(1)
    seg = Segmenter(SegmentationConfig(appearance_threshold_m=1.0, min_submap_m=3.0))
    labels = [seg.step(frame(i, corridor(rng, 3.0))) for i in range(10)]
    labels += [seg.step(frame(10 + i, corridor(rng, 8.0))) for i in range(10)]
    assert [lb.shift_reason for lb in labels].count("appearance") == 1
    assert labels[10].shift_reason == "appearance" and labels[10].delta_app == pytest.approx(5.0, rel=0.05)
    assert max(lb.delta_app for lb in labels[11:]) < 0.1


def test_node_ids_global_sequential_and_new_submap_new_node() -> None:
    rng = np.random.default_rng(2)
    seg = Segmenter(SegmentationConfig(node_length_m=10.0, min_submap_m=3.0))
    labels = []
    for i in range(120):
        width = 3.0 if (i // 37) % 2 == 0 else 7.0  # appearance shifts at 37, 74, 111
        labels.append(seg.step(frame(i, corridor(rng, width), delta=(0.5, 0.0, 0.0))))
    nodes = np.array([lb.node_id for lb in labels])
    subs = np.array([lb.submap_id for lb in labels])
    assert nodes[0] == 0 and np.all(np.diff(nodes) >= 0) and np.all(np.diff(nodes) <= 1)
    assert set(np.unique(nodes)) == set(range(nodes.max() + 1))
    for i in np.flatnonzero(np.diff(subs)) + 1:
        assert labels[i].submap_shift and labels[i].node_shift and nodes[i] == nodes[i - 1] + 1
    for n in np.unique(nodes):  # every node lies in one submap and is at most node_length_m long
        assert len(np.unique(subs[nodes == n])) == 1
        tr = np.array([lb.travelled_m for lb in labels])[nodes == n]
        assert tr.max() - tr.min() < 10.0
    assert subs.max() == 3


def test_dead_reckoned_pose_and_submap_clouds_local_frame() -> None:
    seg, clouds = Segmenter(), SubmapClouds()
    steps = [(0, 0, 0), (1, 0, np.pi / 2), (1, 0, 0), (2, 0, 0)]
    for i, d in enumerate(steps):
        f = frame(i, delta=d)
        clouds.add(f, seg.step(f))
    lb = seg.step(frame(4, delta=(0.0, 0.0, 0.0)))
    np.testing.assert_allclose(lb.odom_pose, [1.0, 3.0, np.pi / 2], atol=1e-12)
    assert lb.travelled_m == pytest.approx(4.0)
    pts = scan_points_body(frame(0, np.array([1.0, 2.0, np.nan, 30.0, -1.0]), n=5))
    expect = [[0.0, -1.0], [2 * np.cos(-np.pi / 4), 2 * np.sin(-np.pi / 4)]]
    np.testing.assert_allclose(pts, expect, atol=1e-6)
    # first frame sits at the submap origin: its points are its body-frame points
    np.testing.assert_allclose(clouds.points(0)[:D], scan_points_body(frame(0)), atol=1e-5)
    np.testing.assert_allclose(clouds.origin(0), [0, 0, 0])


def test_clean_ranges_counts_and_clamps() -> None:
    z = np.array([1.0, np.nan, np.inf, -np.inf, -2.0, 50.0, 30.0])
    out, n_bad = clean_ranges(z, 30.0)
    np.testing.assert_array_equal(out, [1.0, 30.0, 30.0, 0.0, 0.0, 30.0, 30.0])
    assert n_bad == 5
    assert wavelet_signature(np.ones(361)).shape == (46,)


BAD = {
    "duplicate seq": lambda: frame(4),
    "out of order seq": lambda: frame(2),
    "beam count change": lambda: frame(5, n=90),
    "non-finite odometry": lambda: frame(5, delta=(np.nan, 0.0, 0.0)),
    "odometry jump": lambda: frame(5, delta=(500.0, 0.0, 0.0)),
    "2-D ranges": lambda: Frame(5, 0.5, np.ones((2, D), np.float32), -1.5, 0.01, 30.0, np.zeros(3)),
    "bad max range": lambda: Frame(5, 0.5, np.ones(D, np.float32), -1.5, 0.01, float("nan"), np.zeros(3)),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_frames_rejected_and_state_untouched(case: str) -> None:
    rng = np.random.default_rng(3)
    a, b = Segmenter(), Segmenter()
    for i in range(5):
        f = frame(i, corridor(rng, 3.0))
        a.step(f)
        b.step(f)
    with pytest.raises(FrameRejected) as err:
        a.step(BAD[case]())
    assert "seq=" in str(err.value) and err.value.reason
    nxt = frame(5, corridor(rng, 3.0))
    la, lb = a.step(nxt), b.step(nxt)  # the rejected frame left no trace
    assert la.seq == lb.seq and la.node_id == lb.node_id and la.delta_app == lb.delta_app
    np.testing.assert_array_equal(la.odom_pose, lb.odom_pose)


def test_dirty_but_valid_frames_never_crash() -> None:
    seg = Segmenter()
    z = np.full(D, 4.0)
    z[::7] = np.nan
    z[::11] = -1.0
    z[::13] = np.inf
    seg.step(frame(0, z))
    assert seg.n_cleaned_beams > 0
    lb = seg.step(frame(1, np.full(D, 30.0)))  # all max range (open field)
    assert np.isfinite(lb.delta_app)
    lb = seg.step(frame(2, np.full(D, 30.0), delta=(0.0, 0.0, 0.0)))  # standing still
    assert lb.travelled_m == pytest.approx(1.0)
    lb = seg.step(frame(3, np.full(D, 30.0), delta=(-1.0, 0.0, 3.0)))  # reversing + heading jump
    assert lb.travelled_m == pytest.approx(2.0) and -np.pi <= lb.odom_pose[2] <= np.pi
