"""LCAI core: pose algebra identities, configuration from odometry, image georeference, GVF solvers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hiermap.lcai.config import ConfigurationConfig
from hiermap.lcai.configuration import build_configuration, dead_reckon, ground_truth_origins
from hiermap.lcai.gvf import gvf_explicit, gvf_sparse
from hiermap.lcai.image import bilinear, pixel_to_world, world_to_pixel
from hiermap.lcai.poses import chain, compose, inverse, relative, transform_points, unchain, wrap_angle
from hiermap.lcai.synthetic import label_by_distance
from hiermap.types import Frame, GeoImage


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-50, 50, (n, 2)), rng.uniform(-np.pi, np.pi, n)])


def test_pose_algebra_identities() -> None:
    rng = np.random.default_rng(1)
    a, b, c = _poses(rng, 50), _poses(rng, 50), _poses(rng, 50)
    ident = compose(a, inverse(a))
    assert np.allclose(ident, 0, atol=1e-9)
    assert np.allclose(compose(compose(a, b), c), compose(a, compose(b, c)), atol=1e-9)
    assert np.allclose(compose(a, relative(a, b)), b, atol=1e-9)
    assert np.allclose(relative(a, b), compose(inverse(a), b), atol=1e-9)
    # eq 4.9 written out for one pair
    x = relative(a[0], b[0])
    d = b[0, :2] - a[0, :2]
    ct, st = np.cos(a[0, 2]), np.sin(a[0, 2])
    assert np.allclose(x[:2], [ct * d[0] + st * d[1], -st * d[0] + ct * d[1]])
    assert np.isclose(x[2], wrap_angle(b[0, 2] - a[0, 2]))


def test_chain_matches_sequential_compose_and_is_vectorized() -> None:
    rng = np.random.default_rng(2)
    L0 = _poses(rng, 4)
    rel = np.concatenate([rng.normal(0, 5, (4, 7, 2)), rng.normal(0, 0.5, (4, 7, 1))], axis=-1)
    out = chain(L0, rel)
    assert out.shape == (4, 8, 3)
    for p in range(4):
        pose = L0[p]
        assert np.allclose(out[p, 0], pose)
        for s in range(7):
            pose = compose(pose, rel[p, s])
            assert np.allclose(out[p, s + 1], pose, atol=1e-9)
    assert np.allclose(unchain(out), np.concatenate([rel[..., :2], wrap_angle(rel[..., 2:])], -1), atol=1e-9)
    pts = rng.normal(0, 3, (5, 2))
    w = transform_points(L0[0], pts)
    back = transform_points(inverse(L0[0]), w)
    assert np.allclose(back, pts, atol=1e-9)


def _straight_frames(n: int, step: float, turn: float, rng: np.random.Generator) -> list[Frame]:
    frames, pose = [], np.zeros(3)
    for k in range(n):
        delta = np.zeros(3) if k == 0 else np.array([step, 0.0, turn])
        if k:
            pose = compose(pose, delta)
        frames.append(
            Frame(
                seq=k,
                stamp_s=float(k),
                ranges_m=rng.uniform(2, 9, 61).astype(np.float32),
                angle_min_rad=-np.pi / 2,
                angle_increment_rad=np.pi / 60,
                max_range_m=10.0,
                odom_delta=delta,
                gt_pose=pose.copy(),
            )
        )
    return frames


def test_configuration_reproduces_dead_reckoned_poses() -> None:
    rng = np.random.default_rng(3)
    frames = _straight_frames(120, 0.5, 0.02, rng)
    labels = label_by_distance(frames, 10.0)
    conf, clouds = build_configuration(frames, labels, ConfigurationConfig(max_points_per_submap=100))
    poses = dead_reckon(frames)
    starts = [i for i, lb in enumerate(labels) if lb.submap_shift]
    assert np.allclose(conf.poses, poses[starts])
    assert np.allclose(chain(conf.poses[0], conf.rel), conf.poses, atol=1e-9)
    assert np.allclose(ground_truth_origins(frames, labels), poses[starts])  # gt = odometry here
    assert conf.rel_cov.shape == (len(starts) - 1, 3, 3)
    assert np.all(np.linalg.eigvalsh(conf.rel_cov) > 0)  # floors: no zero variance (Δy = 0 here)
    assert all(c.shape[1] == 2 and 0 < c.shape[0] <= 100 for c in clouds)
    # a submap's points, taken back to the world, match the first frame's beams at its pose
    f0 = frames[starts[1]]
    ang = f0.angle_min_rad + f0.angle_increment_rad * np.arange(61)
    r = f0.ranges_m.astype(float)
    world_beams = transform_points(poses[starts[1]], np.column_stack([r * np.cos(ang), r * np.sin(ang)]))
    world_cloud = transform_points(conf.poses[1], clouds[1])
    d = np.min(np.linalg.norm(world_cloud[:, None] - world_beams[None], axis=-1), axis=1)
    assert np.sum(d < 1e-6) > 0


def test_image_world_pixel_round_trip_and_bilinear() -> None:
    img = GeoImage(np.zeros((40, 50), np.uint8), np.array([100.0, 200.0]), 0.5, rotation_rad=0.3)
    rng = np.random.default_rng(4)
    uv = rng.uniform(0, 40, (30, 2))
    assert np.allclose(world_to_pixel(img, pixel_to_world(img, uv)), uv)
    # convention: pixel (0, 0) centre is the origin; one column east (rotation 0) is +m_per_px in x
    img0 = GeoImage(np.zeros((4, 4), np.uint8), np.array([10.0, 20.0]), 2.0)
    assert np.allclose(pixel_to_world(img0, np.array([1.0, 1.0])), [12.0, 18.0])
    field = np.add.outer(np.arange(40.0), 2 * np.arange(50.0))  # v + 2u: bilinear is exact on it
    assert np.allclose(bilinear(field, uv), uv[:, 1] + 2 * uv[:, 0])


def test_gvf_explicit_and_sparse_solvers_agree() -> None:
    f = np.zeros((28, 30))
    cv2.line(f, (3, 4), (26, 20), 1.0, 1)
    cv2.circle(f, (20, 7), 4, 1.0, 1)
    f = cv2.GaussianBlur(f, (0, 0), 1.0)
    f /= f.max()
    amg = gvf_sparse(f, 0.2, "amg", tol=1e-10)
    direct = gvf_sparse(f, 0.2, "splu")
    expl = gvf_explicit(f, 0.2, iterations=6000, dt=1.0)
    scale = np.abs(direct).max()
    assert np.abs(amg - direct).max() < 1e-6 * scale
    assert np.abs(expl - direct).max() < 1e-3 * scale
    few = gvf_explicit(f, 0.2, iterations=20)
    assert np.abs(few - direct).max() > 1e-2 * scale  # the solvers are not trivially equal
    # the field points towards the edges from afar (capture range): at (row 25, col 3) it points up/right
    v = direct[25, 3]
    assert v[1] < 0 or v[0] > 0


def test_configuration_bad_labels() -> None:
    from hiermap.lcai.config import LcaiError

    rng = np.random.default_rng(5)
    frames = _straight_frames(10, 0.5, 0.0, rng)
    labels = label_by_distance(frames, 1.0)
    with pytest.raises(LcaiError, match="labels"):
        build_configuration(frames, labels[:-1])
    with pytest.raises(LcaiError, match="decreases"):
        build_configuration(frames, labels[::-1])
