"""LCAI on roadmaps: the legend's facade edge map and the on-road term (legend.py, road.py).

The Monaco checks run on the bundled recording (`recordings/monaco.mcap`, its OSM roadmap and the
ground truth): they show the cause of the old failure (Canny edges are road-band borders, not the
facades the laser sees) and that the facade map and the on-road term prefer the true configuration.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from hiermap.lcai.config import LcaiConfig, LcaiError
from hiermap.lcai.configuration import build_configuration, ground_truth_origins, submap_paths
from hiermap.lcai.image import bilinear, distance_px, edge_map, world_to_pixel
from hiermap.lcai.legend import facade_edges, resolve_edge_method, structure_gray
from hiermap.lcai.optimize import build_model
from hiermap.lcai.road import path_samples, road_cost_and_force, road_distance, road_gray
from hiermap.se2 import transform_points
from hiermap.types import GeoImage

MONACO = Path(__file__).resolve().parents[1] / "recordings" / "monaco.mcap"


def _toy_roadmap(source: str = "osm:toy.osm") -> GeoImage:
    """White 80×80 px map: a grey-90 building (rows 10..29, cols 20..59) and a black road band
    (anti-aliased, 6 px) along row 40, drawn as hiermap.sim.image draws a roadmap."""
    px = np.full((80, 80), 255, np.uint8)
    cv2.rectangle(px, (20, 10), (59, 29), 90, -1)
    cv2.line(px, (0, 40), (79, 40), 0, 6, cv2.LINE_AA)
    return GeoImage(px, np.array([0.0, 80.0]), 1.0, 0.0, source)


def test_legend_is_known_only_for_hiermap_osm_roadmaps() -> None:
    img = _toy_roadmap()
    assert structure_gray(img) == (45.0, 172.5)
    assert road_gray(img) == (0.0, 44.5)
    other = _toy_roadmap("uav photo")
    assert structure_gray(other) is None and road_gray(other) is None
    assert resolve_edge_method(other, "auto", None, "gradient") == ("gradient", None)
    assert resolve_edge_method(img, "auto", None, "gradient") == ("structure", (45.0, 172.5))
    assert resolve_edge_method(other, "auto", (10.0, 20.0), "canny") == ("structure", (10.0, 20.0))
    assert resolve_edge_method(img, "canny", None, "gradient") == ("canny", None)


def test_facade_edges_are_the_building_outline_not_the_road_band() -> None:
    img = _toy_roadmap()
    edges = facade_edges(img, structure_gray(img))
    rows, cols = np.nonzero(edges)
    assert rows.min() == 10 and rows.max() == 29 and cols.min() == 20 and cols.max() == 59
    assert not edges[33:48].any()  # the anti-aliased road borders give no edge
    # the interior of the building is not an edge; its border is, all the way round
    assert not edges[12:28, 22:58].any() and edges[10, 20:60].all() and edges[10:30, 59].all()
    e2, f = edge_map(img, "structure", 2.0, structure_gray(img))
    assert np.array_equal(e2, edges) and f.max() == pytest.approx(1.0)
    with pytest.raises(LcaiError, match="structure_gray"):
        edge_map(img, "structure", 2.0, None)
    with pytest.raises(LcaiError, match="no pixel"):
        facade_edges(img, (200.0, 250.0))
    with pytest.raises(LcaiError, match="low < high"):
        facade_edges(img, (100.0, 50.0))


def test_road_distance_and_force_point_onto_the_road() -> None:
    img = _toy_roadmap()
    d = road_distance(img, road_gray(img))
    assert d[40, 5] == 0.0 and d[40, 70] == 0.0
    assert d[20, 5] > d[30, 5] > 0.0  # farther from the band, farther from the road
    cost, force = road_cost_and_force(img, road_gray(img), 1.5, 0.2)
    assert cost[40, 10] == pytest.approx(0.0, abs=1e-6)
    assert cost[10, 10] == pytest.approx(-np.log(0.2), rel=1e-3)
    assert force[25, 10, 1] > 0.9 and force[60, 10, 1] < -0.9  # rows grow downwards: towards row 40
    assert np.all(force[40, :] == 0.0)
    pts, mask = path_samples([np.zeros((0, 2)), np.arange(20.0).reshape(10, 2)], 4)
    assert pts.shape == (2, 4, 2) and mask.tolist() == [0.0, 1.0]
    assert np.allclose(pts[1, 0], [0, 1]) and np.allclose(pts[1, -1], [18, 19])
    with pytest.raises(LcaiError, match="no road pixel"):
        road_distance(img, (250.0, 252.0))


@pytest.fixture(scope="module")
def monaco():
    from hiermap.segmentation import SegmentationConfig, Segmenter
    from schemas.recording import read_frames, read_images

    frames = list(read_frames(MONACO))
    seg = Segmenter(SegmentationConfig(min_submap_m=40))
    labels = [seg.step(f) for f in frames]
    image = read_images(MONACO)[-1]
    conf, clouds = build_configuration(frames, labels, start_pose=frames[0].gt_pose)
    gt = ground_truth_origins(frames, labels)
    paths = submap_paths(frames, labels, start_pose=frames[0].gt_pose)
    return image, conf, clouds, gt, paths


def _share_within_1px(image: GeoImage, edges: np.ndarray, poses: np.ndarray, clouds) -> float:
    pts = np.concatenate([transform_points(poses[s], c) for s, c in enumerate(clouds)])
    d = bilinear(distance_px(edges), world_to_pixel(image, pts), outside=99.0)
    return float(np.mean(d < 1.0))


def test_monaco_laser_points_lie_on_the_facade_edges_not_on_canny(monaco) -> None:
    image, conf, clouds, gt, _paths = monaco
    band = structure_gray(image)
    assert band is not None  # the recording's roadmap carries hiermap's OSM source
    facade = facade_edges(image, band)
    canny, _ = edge_map(image, "canny", 2.0)
    at_truth = _share_within_1px(image, facade, gt, clouds)
    assert at_truth > 0.85
    assert _share_within_1px(image, canny, gt, clouds) < 0.5
    assert _share_within_1px(image, facade, conf.poses, clouds) < 0.6 * at_truth  # odometry drifted off


def test_monaco_energy_prefers_the_truth_with_the_facade_map_and_the_road_term(monaco) -> None:
    image, conf, clouds, gt, paths = monaco
    cfg = LcaiConfig(loop_relation="coincide")
    model, _f, _d = build_model(conf, clouds, image, cfg, paths=paths)
    assert model.road_cost is not None
    gt_parts, odo_parts = model.parts(gt), model.parts(conf.poses)
    assert gt_parts["E_ext"] < 0.85 * odo_parts["E_ext"]
    assert gt_parts["E_road"] < 0.5 * odo_parts["E_road"]
    off, _f, _d = build_model(conf, clouds, image, cfg.model_copy(update={"road_term": "off"}), paths=paths)
    assert off.road_cost is None and "E_road" not in off.parts(gt)
    old, _f, _d = build_model(conf, clouds, image, cfg.model_copy(update={"edge_method": "gradient"}))
    assert old.parts(gt)["E_ext"] > 0.98 * old.parts(conf.poses)["E_ext"]  # the old failure
    with pytest.raises(LcaiError, match="paths"):
        build_model(conf, clouds, image, cfg, paths=paths[:-1])


@pytest.mark.slow
def test_monaco_lcai_meets_the_issue_targets(monaco) -> None:
    """Issue #5 on Monaco (≈ 40 s): LCAI ≤ 0.5 × mapping-only, below the Kümmerle-style peer, ≤ 2 px."""
    from hiermap.lcai.evaluation import evaluate
    from hiermap.segmentation import SegmentationConfig, Segmenter
    from schemas.recording import read_frames

    image = monaco[0]
    frames = list(read_frames(MONACO))
    seg = Segmenter(SegmentationConfig(min_submap_m=40))
    labels = [seg.step(f) for f in frames]
    ev = evaluate(frames, labels, image, methods=("odometry", "mapping_only", "kummerle", "lcai_ga", "lcai"))
    rms = {k: r.rms_m for k, r in ev.methods.items()}
    assert rms["lcai"] <= 0.5 * rms["mapping_only"]
    assert rms["lcai"] < rms["kummerle"]
    assert rms["lcai"] / image.m_per_px <= 2.0
    assert rms["lcai"] < rms["odometry"]
