"""OSM world on the real Monaco extract: parsing, projection, route on roads, laser on buildings."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hiermap.errors import InputError
from hiermap.sim import OSM_ATTRIBUTION, OsmConfig, SimResult, simulate_osm
from hiermap.sim.analysis import find_revisits
from hiermap.sim.image import world_to_pixel
from hiermap.sim.osm import parse_osm

MONACO = Path("/work/shared/datasets/osm_roadmap_fixtures/monaco.osm.gz")
pytestmark = pytest.mark.skipif(not MONACO.is_file(), reason="Monaco OSM fixture not available")


@pytest.fixture(scope="module")
def runs() -> list[SimResult]:
    return simulate_osm(MONACO, OsmConfig(length_m=800.0, vehicles=2))


def _seg_dist(pts: np.ndarray, segs: np.ndarray, reach: float) -> np.ndarray:
    """Distance of each point to the nearest of `segs` (M, 4) among those with a midpoint within reach."""
    tree = cKDTree(0.5 * (segs[:, :2] + segs[:, 2:]))
    out = np.full(len(pts), np.inf)
    for n, cand in enumerate(tree.query_ball_point(pts, reach)):
        if not cand:
            continue
        s = segs[cand]
        ab = s[:, 2:] - s[:, :2]
        t = np.clip(np.sum((pts[n] - s[:, :2]) * ab, 1) / np.maximum(np.sum(ab**2, 1), 1e-12), 0.0, 1.0)
        out[n] = np.min(np.hypot(*(pts[n] - s[:, :2] - t[:, None] * ab).T))
    return out


def test_parser_counts_match_the_fixture_description() -> None:
    nodes, ways = parse_osm(MONACO)
    assert len(nodes) == 13739  # SOURCES.md: 13,739 nodes, 866 highway ways, 962 building ways
    assert sum("highway" in t for _, t in ways) == 866
    assert sum("building" in t for _, t in ways) == 962


def test_world_projection_and_metadata(runs: list[SimResult]) -> None:
    meta = runs[0].metadata
    # SOURCES.md: the preview is centred on the median of the building nodes, lat 43.7366523 lon 7.4209981
    assert float(meta["world_lat0"]) == pytest.approx(43.7366523, abs=1e-7)
    assert float(meta["world_lon0"]) == pytest.approx(7.4209981, abs=1e-7)
    assert meta["attribution"] == OSM_ATTRIBUTION and "OpenStreetMap" in runs[0].image.source
    world = runs[0].world
    assert world is not None and len(world.polygons) > 500
    assert np.abs(world.roads.nodes_xy).max() <= 600.0


def test_route_stays_on_roads_and_revisits_both_ways(runs: list[SimResult]) -> None:
    world = runs[0].world
    assert world is not None
    roads = np.column_stack([world.roads.nodes_xy[world.roads.edges[:, 0]],
                             world.roads.nodes_xy[world.roads.edges[:, 1]]])
    for r in runs:
        gt = r.gt_poses
        d = _seg_dist(gt[:, :2], roads, 200.0)
        assert d.max() < OsmConfig().lateral_limit_m + 1.5, "the vehicle left the road"
        length = float(r.metadata["length_m"])
        assert 0.85 * 800 <= length <= 1.1 * 800
    rv = find_revisits(runs[0].gt_poses)
    assert (~rv.opposite).sum() >= 20 and rv.opposite.sum() >= 20
    d12, _ = cKDTree(runs[0].gt_poses[:, :2]).query(runs[1].gt_poses[:, :2])
    assert np.mean(d12 < 3.0) > 0.02, "vehicle 2 passes through vehicle 1's area"


def test_laser_sees_building_outlines(runs: list[SimResult]) -> None:
    world = runs[0].world
    assert world is not None
    frames = runs[0].frames
    ranges = np.array([f.ranges_m for f in frames])
    max_r = frames[0].max_range_m
    assert np.mean(ranges < max_r) > 0.2
    bearings = frames[0].angle_min_rad + frames[0].angle_increment_rad * np.arange(frames[0].n_beams)
    pts = []
    for f in frames[::25]:
        ok = f.ranges_m < max_r - 0.5
        a = f.gt_pose[2] + bearings[ok]
        pts.append(f.gt_pose[:2] + f.ranges_m[ok, None] * np.column_stack([np.cos(a), np.sin(a)]))
    p = np.concatenate(pts)
    d = _seg_dist(p, world.segments, 60.0)
    # range noise 2 cm; ground returns (pitch) and rare spurious beams are not on a wall
    assert np.mean(d < 0.1) > 0.85


def test_roadmap_image_has_roads_under_the_route(runs: list[SimResult]) -> None:
    img = runs[0].image
    assert img.pixels.ndim == 2 and img.pixels.dtype == np.uint8
    assert set(np.unique(img.pixels[::7, ::7])) >= {0, 90, 255}
    rc = np.round(world_to_pixel(img, runs[0].gt_poses[:, :2])).astype(int)
    assert np.mean(img.pixels[rc[:, 0], rc[:, 1]] < 60) > 0.9
    assert img.m_per_px == 1.0 and math.isclose(img.rotation_rad, 0.0)


def test_bad_osm_files_raise_input_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        parse_osm(tmp_path / "nope.osm")
    bad = tmp_path / "bad.osm.gz"
    bad.write_bytes(gzip.compress(b"<osm><node id='1' lat='x'"))
    with pytest.raises(InputError, match="not valid OSM"):
        parse_osm(bad)
    empty = tmp_path / "empty.osm"
    empty.write_text("<osm version='0.6'><node id='1' lat='43.7' lon='7.4'/></osm>")
    with pytest.raises(InputError, match="no drivable highway"):
        simulate_osm(empty, OsmConfig())
