"""Jungle world runs (thesis §3.6.2): revisits, hard-to-distinguish scans, odometry drift, image.

One short run in a small world is shared by the tests (module fixture, a few seconds).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hiermap.sim import ImageConfig, JungleConfig, SimResult, simulate_jungle
from hiermap.sim.analysis import find_revisits
from hiermap.sim.image import world_to_pixel
from hiermap.sim.odometry import dead_reckon

SMALL = dict(seed=2, length_m=600.0, world_size_m=300.0, junction_spacing_m=70.0)


@pytest.fixture(scope="module")
def run() -> SimResult:
    return simulate_jungle(JungleConfig(**SMALL, image=ImageConfig(offset_m=(6.0, -4.0))))[0]


def _travelled(gt: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(gt[:, :2], axis=0).T))])


def test_frames_follow_the_types_conventions(run: SimResult) -> None:
    f = run.frames
    assert [x.seq for x in f] == list(range(len(f)))
    assert all(x.ranges_m.dtype == np.float32 and x.n_beams == 361 for x in f)
    assert f[0].angle_min_rad == pytest.approx(-math.pi / 2) and f[0].angle_increment_rad == pytest.approx(
        math.pi / 360)
    assert np.all(f[0].odom_delta == 0.0)
    stamps = np.array([x.stamp_s for x in f])
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-6)
    ranges = np.array([x.ranges_m for x in f])
    assert np.isfinite(ranges).all() and (ranges >= 0).all() and (ranges <= f[0].max_range_m).all()
    gt = run.gt_poses
    speed = np.hypot(*np.diff(gt[:, :2], axis=0).T) / 0.1
    assert speed.max() < 3.0 * 1.25 and np.median(speed) > 1.5  # a few m/s
    dth = np.abs((np.diff(gt[:, 2]) + np.pi) % (2 * np.pi) - np.pi)
    assert dth.max() < math.radians(15)  # smooth heading through turns (10 Hz)


def test_route_revisits_places_in_both_directions(run: SimResult) -> None:
    rv = find_revisits(run.gt_poses, radius_m=3.0, away_m=10.0)
    trav = _travelled(run.gt_poses)
    assert np.all(trav[rv.query] - trav[rv.match] > 10.0)
    assert (~rv.opposite).sum() >= 20, "same-direction revisits"
    assert rv.opposite.sum() >= 20, "opposite-direction revisits"


def test_raw_scans_are_not_trivially_matched_but_carry_place_information(run: SimResult) -> None:
    """Euclidean nearest neighbour of raw scans must not solve loop detection (no landmarks)."""
    gt = run.gt_poses
    scans = np.array([f.ranges_m for f in run.frames], np.float64)
    assert scans.std(axis=0).mean() > 3.0  # the scans are not constant
    assert np.abs(np.diff(scans, axis=0)).mean() > 0.5
    rv = find_revisits(gt)
    trav = _travelled(gt)
    hit, chance = [], []
    for i in rv.query:
        cand = np.nonzero(trav < trav[i] - 30.0)[0]
        j = cand[np.argmin(np.linalg.norm(scans[cand] - scans[i], axis=1))]
        hit.append(np.hypot(*(gt[j, :2] - gt[i, :2])) < 5.0)
        chance.append(np.mean(np.hypot(*(gt[cand, :2] - gt[i, :2]).T) < 5.0))
    hit_a, opp = np.array(hit), rv.opposite
    assert hit_a.mean() < 0.8, f"raw-scan NN recognises {hit_a.mean():.2f} of revisits: too easy"
    assert hit_a[opp].mean() < 0.5
    assert hit_a[~opp].mean() > 5 * np.mean(chance), "scans should still say something about the place"


def test_no_geometric_landmarks_and_a_clear_ragged_corridor() -> None:
    cfg = JungleConfig(**SMALL)
    world = simulate_jungle(cfg.model_copy(update={"length_m": 30.0}))[0].world
    assert world is not None
    seg_len = np.hypot(*(world.segments[:, 2:] - world.segments[:, :2]).T)
    assert seg_len.max() < 2.5  # no walls: only small bush outlines
    d, _ = cKDTree(world.roads.centreline_points(0.25)).query(world.circles[:, :2])
    clear = d - world.circles[:, 2]
    assert clear.min() > cfg.road_half_width_m + cfg.edge_margin_min_m - 0.2
    near = clear[clear < cfg.road_half_width_m + cfg.edge_margin_max_m + 2.0]
    assert np.std(near) > 0.5  # vegetation edge at random distances, not a straight wall
    assert len(world.circles) > 5000 and len(world.clearings) == cfg.n_clearings


def test_hits_lie_on_trunks_or_bushes() -> None:
    from hiermap.sim.laser import RayCaster

    res = simulate_jungle(JungleConfig(**SMALL, n_frames=40))[0]
    world = res.world
    assert world is not None
    caster = RayCaster(world, JungleConfig().laser)
    ctree = cKDTree(world.circles[:, :2])
    stree = cKDTree(0.5 * (world.segments[:, :2] + world.segments[:, 2:]))
    bearings = -math.pi / 2 + math.pi / 360 * np.arange(361)
    for f in res.frames[::10]:
        r = caster.cast(f.gt_pose)
        ok = np.isfinite(r)
        assert ok.mean() > 0.5
        a = f.gt_pose[2] + bearings[ok]
        pts = f.gt_pose[:2] + r[ok, None] * np.column_stack([np.cos(a), np.sin(a)])
        _, k = ctree.query(pts, k=8)  # the hit trunk is among the nearest centres
        c = world.circles[k]
        to_surface = np.hypot(pts[:, None, 0] - c[..., 0], pts[:, None, 1] - c[..., 1]) - c[..., 2]
        on_trunk = np.min(np.abs(to_surface), axis=1) < 1e-6
        dseg = np.full(len(pts), np.inf)
        for n, cand in enumerate(stree.query_ball_point(pts, 1.3)):  # segments are < 2.5 m long
            s = world.segments[cand]
            ab = s[:, 2:] - s[:, :2]
            t = np.clip(np.sum((pts[n] - s[:, :2]) * ab, 1) / np.sum(ab**2, 1), 0.0, 1.0)
            dseg[n] = np.min(np.hypot(*(pts[n] - s[:, :2] - t[:, None] * ab).T), initial=np.inf)
        assert np.all(on_trunk | (dseg < 1e-6))


def test_odometry_drifts_by_a_bounded_nonzero_amount(run: SimResult) -> None:
    gt = run.gt_poses
    odo = np.array([f.odom_delta for f in run.frames])
    dr = dead_reckon(odo, gt[0])
    err = np.hypot(*(dr[:, :2] - gt[:, :2]).T)
    length = _travelled(gt)[-1]
    assert err[-1] > 0.2, "odometry must not be ground truth"
    assert err.max() < 0.05 * length + 1.0
    step_true = np.hypot(*np.diff(gt[:, :2], axis=0).T)
    step_odo = np.hypot(odo[1:, 0], odo[1:, 1])
    assert np.sum(step_odo) == pytest.approx(np.sum(step_true), rel=0.08)
    heading_err = (dr[:, 2] - gt[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert 0.0 < np.abs(heading_err).max() < math.radians(10)


def test_image_georeference_puts_the_track_on_road_pixels(run: SimResult) -> None:
    img = run.image
    assert img.pixels.ndim == 3 and img.pixels.dtype == np.uint8
    true_origin = np.array([float(v) for v in run.metadata["image_true_origin_xy_m"].split(",")])
    gt = run.gt_poses[:, :2]

    def on_road(origin: np.ndarray) -> float:
        from hiermap.types import GeoImage

        geo = GeoImage(img.pixels, origin, img.m_per_px, 0.0)
        rc = np.round(world_to_pixel(geo, gt)).astype(int)
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < img.pixels.shape[0]) & (rc[:, 1] >= 0) & (
            rc[:, 1] < img.pixels.shape[1])
        red = np.zeros(len(gt))
        red[inside] = img.pixels[rc[inside, 0], rc[inside, 1], 0]
        return float(np.mean(red > 140))  # earth track ~186, canopy ~40, clearing ~112

    assert on_road(true_origin) > 0.95
    # the stated georeference is off by the configured 6 m, -4 m: the track misses the road there
    np.testing.assert_allclose(img.origin_xy_m - true_origin, [6.0, -4.0], atol=1e-9)
    assert on_road(img.origin_xy_m) < 0.6


def test_same_seed_same_run_other_seed_other_run() -> None:
    cfg = JungleConfig(**{**SMALL, "n_frames": 60})
    a, b = simulate_jungle(cfg)[0], simulate_jungle(cfg)[0]
    c = simulate_jungle(cfg.model_copy(update={"seed": 3}))[0]
    assert all(np.array_equal(x.ranges_m, y.ranges_m) and np.array_equal(x.odom_delta, y.odom_delta)
               for x, y in zip(a.frames, b.frames, strict=True))
    assert np.array_equal(a.image.pixels, b.image.pixels)
    assert not np.array_equal(a.frames[30].ranges_m, c.frames[30].ranges_m)


def test_two_vehicles_share_world_image_and_area() -> None:
    cfg = JungleConfig(**{**SMALL, "length_m": 400.0, "vehicles": 2})
    v1, v2 = simulate_jungle(cfg)
    assert (v1.vehicle, v2.vehicle) == ("ugv1", "ugv2")
    assert v1.image is v2.image and v1.world is v2.world
    d, _ = cKDTree(v1.gt_poses[:, :2]).query(v2.gt_poses[:, :2])
    assert np.mean(d < 3.0) > 0.05, "vehicle 2 must drive through part of vehicle 1's area"
    assert np.mean(d < 3.0) < 1.0 and not np.allclose(v1.gt_poses[0], v2.gt_poses[0])


def test_misregistration_rotates_the_stated_georeference_about_the_image_centre() -> None:
    from hiermap.sim.image import render_image
    from hiermap.sim.world import RoadGraph, World

    line = np.column_stack([np.linspace(-100.0, 100.0, 201), np.zeros(201)])
    roads = RoadGraph.build(line[[0, -1]], np.array([[0, 1]]), [line])
    world = World(kind="jungle", bounds_xy_m=np.array([-100, -100, 100, 100.0]), roads=roads,
                  road_half_width_m=2.5)
    cfg = ImageConfig(rotation_deg=3.0, offset_m=(5.0, 2.0), margin_m=10.0)
    img, meta = render_image(world, cfg, np.random.default_rng(0), np.array([-100, -20, 100, 20.0]))
    r, c = np.nonzero(img.pixels[:, :, 0] > 140)
    a = img.rotation_rad
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    stated = img.origin_xy_m + (rot @ np.vstack([c * img.m_per_px, -r * img.m_per_px])).T
    slope, icpt = np.polyfit(stated[:, 0], stated[:, 1], 1)
    assert math.degrees(math.atan(slope)) == pytest.approx(3.0, abs=0.05)
    assert icpt == pytest.approx(2.0 - 5.0 * math.tan(math.radians(3.0)), abs=0.3)  # line through (5, 2)
    # the true georeference puts the road on y = 0
    true_o = np.array([float(v) for v in meta["image_true_origin_xy_m"].split(",")])
    assert np.abs(true_o[1] - r * img.m_per_px).max() <= 2.5 + 1.0
