"""Laser model of the simulator: exact ray casting against known geometry, and the noise model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hiermap.sim.config import LaserConfig
from hiermap.sim.laser import LaserNoise, RayCaster
from hiermap.sim.world import RoadGraph, World, polygons_to_segments


def _world(circles=(), polygons=()) -> World:
    roads = RoadGraph.build(np.zeros((2, 2)), np.array([[0, 1]]), [np.array([[0.0, 0.0], [1.0, 0.0]])])
    return World(kind="test", bounds_xy_m=np.array([-50, -50, 50, 50.0]), roads=roads, road_half_width_m=2.0,
                 circles=np.array(circles, float).reshape(-1, 3),
                 segments=polygons_to_segments([np.array(p, float) for p in polygons]),
                 polygons=tuple(np.array(p, float) for p in polygons))


def test_circle_ahead_gives_analytic_ranges() -> None:
    cfg = LaserConfig()
    caster = RayCaster(_world(circles=[(10.0, 0.0, 1.0)]), cfg)
    r = caster.cast(np.array([0.0, 0.0, 0.0]))
    bearings = cfg.angle_min_rad + cfg.angle_increment_rad * np.arange(cfg.n_beams)
    # analytic: ray t*u hits circle |t u - c| = R where b = c.u, t = b - sqrt(b^2 - |c|^2 + R^2)
    b = 10.0 * np.cos(bearings)
    disc = b**2 - 100.0 + 1.0
    expected = np.where((disc >= 0) & (b > 0), b - np.sqrt(np.maximum(disc, 0)), np.inf)
    np.testing.assert_allclose(r, expected, atol=1e-9)
    assert np.isfinite(r).sum() == np.isfinite(expected).sum() > 5
    assert r[180] == pytest.approx(9.0)


def test_heading_rotates_the_scan_and_wall_occludes_the_circle_behind_it() -> None:
    cfg = LaserConfig()
    wall = [(5.0, -20.0), (5.0, 20.0), (5.1, 20.0), (5.1, -20.0)]
    caster = RayCaster(_world(circles=[(10.0, 0.0, 1.0)], polygons=[wall]), cfg)
    r = caster.cast(np.array([0.0, 0.0, 0.0]))
    assert r[180] == pytest.approx(5.0)  # the wall, not the trunk behind it
    bearings = cfg.angle_min_rad + cfg.angle_increment_rad * np.arange(cfg.n_beams)
    front = np.abs(bearings) < math.atan2(20.0, 5.0) - 1e-3
    np.testing.assert_allclose(r[front], 5.0 / np.cos(bearings[front]), rtol=1e-9)
    # facing north the wall is on the right: beam at -90 deg (index 0) sees it at 5 m
    r_n = caster.cast(np.array([0.0, 0.0, math.pi / 2]))
    assert r_n[0] == pytest.approx(5.0)
    assert np.isinf(r_n[360])


def test_targets_out_of_range_are_culled_and_inside_circle_is_ignored() -> None:
    cfg = LaserConfig(max_range_m=20.0)
    caster = RayCaster(_world(circles=[(30.0, 0.0, 1.0), (0.0, 0.0, 0.5)]), cfg)
    assert np.isinf(caster.cast(np.array([0.0, 0.0, 0.0]))).all()


def test_noise_model_reports_max_range_and_is_seeded() -> None:
    cfg = LaserConfig(pitch_std_deg=0.0)
    exact = np.full(cfg.n_beams, 10.0)
    exact[:50] = np.inf
    a = LaserNoise(cfg, np.random.default_rng(5)).apply(exact, 0.0, 0.0)
    b = LaserNoise(cfg, np.random.default_rng(5)).apply(exact, 0.0, 0.0)
    assert a.dtype == np.float32 and np.array_equal(a, b)
    assert (a[:50] == cfg.max_range_m).all()
    hits = a[50:][np.abs(a[50:] - 10.0) < 0.2]
    assert len(hits) > 290
    assert 0.01 < float(np.std(hits)) < 0.03  # sigma = 2 cm
    # nose-down pitch of 3 degrees: the ground is hit at h / tan(3 deg) straight ahead
    g = LaserNoise(LaserConfig(range_noise_std_m=0.0, dropout_prob=0.0, spurious_prob=0.0),
                   np.random.default_rng(0)).apply(np.full(cfg.n_beams, np.inf), math.radians(3.0), 0.0)
    assert g[180] == pytest.approx(1.0 / math.tan(math.radians(3.0)), rel=1e-5)
    assert g[0] == cfg.max_range_m  # sideways beams are not tilted by pitch


def test_laser_config_rejects_a_field_of_view_beyond_pi() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="field of view"):
        LaserConfig(n_beams=721, angle_increment_rad=math.pi / 360)
