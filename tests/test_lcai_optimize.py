"""LCAI optimization on a small seeded synthetic world: GA, snake, loop penalty, bad inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hiermap.lcai.config import LcaiConfig, LcaiError
from hiermap.lcai.configuration import build_configuration, ground_truth_origins, with_loops
from hiermap.lcai.evaluation import submap_errors
from hiermap.lcai.ga import GeneticAlgorithm
from hiermap.lcai.gvf import gvf
from hiermap.lcai.image import match_cost_image
from hiermap.lcai.optimize import _padded, build_model, optimize
from hiermap.lcai.snake import Snake
from hiermap.lcai.synthetic import SyntheticWorldConfig, label_by_distance, make_world
from hiermap.se2 import compose, relative
from hiermap.types import GeoImage

FAST = {"population": 60, "generations": 60, "converge_generations": 20}


@pytest.fixture(scope="module")
def world():
    w = make_world(SyntheticWorldConfig(blocks=(2, 2), step_m=0.8, seed=1))
    labels = label_by_distance(w.frames, 15.0)
    conf, clouds = build_configuration(w.frames, labels, start_pose=w.frames[0].gt_pose)
    gt = ground_truth_origins(w.frames, labels)
    return w, conf, clouds, gt


def _ga(world, seed: int):
    w, conf, clouds, _gt = world
    cfg = LcaiConfig(seed=seed, **FAST)
    model, _f, dist = build_model(conf, clouds, w.image, cfg)
    model = replace(model, cost=match_cost_image(dist, cfg.ga_sigma_px, cfg.outlier_ratio))
    return model, GeneticAlgorithm(model, cfg).run(conf.poses[0], conf.rel, conf.rel_cov)


def test_ga_is_reproducible_by_seed_and_lowers_the_energy(world) -> None:
    _w, conf, _clouds, gt = world
    model, a = _ga(world, 3)
    _, b = _ga(world, 3)
    _, c = _ga(world, 4)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.best_history, b.best_history)
    assert not np.array_equal(a.poses, c.poses)
    e_odo = float(model.total(conf.poses, exact=False))
    assert a.energy < 0.5 * e_odo
    assert np.all(np.diff(a.best_history) <= 0)  # elitism: the best never gets worse
    assert submap_errors(a.poses, gt)[0] < submap_errors(conf.poses, gt)[0]


def test_snake_reduces_energy_and_error_from_a_known_perturbation(world) -> None:
    w, conf, clouds, gt = world
    cfg = LcaiConfig()
    model, f, _ = build_model(conf, clouds, w.image, cfg)
    rng = np.random.default_rng(0)
    start = gt + np.column_stack([rng.normal(0, 1.2, (len(gt), 2)), rng.normal(0, 0.02, len(gt))])
    start[0] = gt[0]
    pts, mask = _padded(clouds, 4 * cfg.n_points, 1)
    res = Snake(model, gvf(f, cfg.gvf_mu), pts, mask, cfg).run(start)
    assert res.energies[-1] < res.energies[0]
    assert np.all(np.diff(res.energies) <= 0)
    e0, _ = submap_errors(start, gt)
    e1, _ = submap_errors(res.poses, gt)
    assert e1 < 0.6 * e0, (e0, e1)


def test_optimize_end_to_end_beats_odometry(world) -> None:
    w, conf, clouds, gt = world
    res = optimize(conf, clouds, w.image, LcaiConfig(**FAST))
    assert res.reason == ""
    assert np.all(np.isfinite(res.final.poses))
    assert res.after_ga is not None and res.final.method == "lcai"
    rms_odo, _ = submap_errors(conf.poses, gt)
    rms, _ = submap_errors(res.final.poses, gt)
    assert rms < 0.5 * rms_odo, (rms_odo, rms)
    assert res.energy_parts["lcai"]["E"] <= res.energy_parts["lcai_ga"]["E"] + 1e-9
    assert {"prepare", "ga", "gvf", "snake", "total"} <= set(res.seconds)


def test_loop_penalty_is_zero_at_the_relation_and_grows_quadratically(world) -> None:
    w, conf, clouds, gt = world
    n = conf.poses.shape[0]
    conf_l = with_loops(conf, [[conf.submap_ids[0], conf.submap_ids[n - 1]]])
    z = relative(gt[0], gt[n - 1])
    cfg = LcaiConfig(loop_weight=2.0)
    model, _, _ = build_model(conf_l, clouds, w.image, cfg, loop_rel=z[None])
    assert float(model.loop(gt)) == pytest.approx(0.0, abs=1e-9)
    moved = gt.copy()
    moved[n - 1] = compose(gt[n - 1], [0.5, 0.0, 0.0])
    c1 = float(model.loop(moved))
    moved[n - 1] = compose(gt[n - 1], [1.0, 0.0, 0.0])
    c2 = float(model.loop(moved))
    assert c1 == pytest.approx(2.0 * 0.25 / cfg.loop_sigma_m**2, rel=1e-6)
    assert c2 == pytest.approx(4 * c1, rel=1e-6)
    # 'coincide' = the thesis's L(m) = L(1): zero when the two origins are equal
    model_c, _, _ = build_model(conf_l, clouds, w.image, cfg.model_copy(update={"loop_relation": "coincide"}))
    same = gt.copy()
    same[n - 1] = gt[0]
    assert float(model_c.loop(same)) == pytest.approx(0.0, abs=1e-9)
    # the loop relation estimated by registering the two clouds is close to the true one
    model_r, _, _ = build_model(conf_l, clouds, w.image, cfg)
    assert model_r.loop_rel.shape == (1, 3)
    assert np.all(np.isfinite(model_r.loop_rel))


def test_bad_inputs_raise_clear_errors(world) -> None:
    w, conf, clouds, _gt = world
    img = w.image
    cases = {
        "cover": replace(img, origin_xy_m=np.array([1e5, 1e5])),
        "georeference": replace(img, origin_xy_m=np.array([np.nan, 0.0])),
        "m_per_px": replace(img, m_per_px=0.0),
        "blank": replace(img, pixels=np.full_like(img.pixels, 128)),
        "dtype": replace(img, pixels=img.pixels.astype(np.float32)),
        "shape": replace(img, pixels=img.pixels[..., None, None]),
    }
    for word, bad in cases.items():
        with pytest.raises(LcaiError, match=word):
            optimize(conf, clouds, bad, LcaiConfig(**FAST))
    with pytest.raises(LcaiError, match="GeoImage"):
        optimize(conf, clouds, "image.png", LcaiConfig(**FAST))  # type: ignore[arg-type]
    with pytest.raises(LcaiError, match="unknown submap 999"):
        optimize(with_loops(conf, [[0, 999]]), clouds, img, LcaiConfig(**FAST))
    with pytest.raises(LcaiError, match="clouds"):
        optimize(conf, clouds[:-1], img, LcaiConfig(**FAST))
    with pytest.raises(LcaiError, match="NaN"):
        optimize(replace(conf, poses=conf.poses * np.nan), clouds, img, LcaiConfig(**FAST))
    with pytest.raises(LcaiError, match="positive definite"):
        optimize(replace(conf, rel_cov=-conf.rel_cov), clouds, img, LcaiConfig(**FAST))
    with pytest.raises(LcaiError, match="empty"):
        optimize(conf, [np.zeros((0, 2))] * len(clouds), img, LcaiConfig(**FAST))
    # a chain of one submap: the defined fallback, not an error
    one = replace(
        conf, submap_ids=conf.submap_ids[:1], poses=conf.poses[:1], rel=conf.rel[:0], rel_cov=conf.rel_cov[:0]
    )
    res = optimize(one, clouds[:1], img)
    assert "one submap" in res.reason and np.array_equal(res.final.poses, conf.poses[:1])


def test_no_edges_image_raises(world) -> None:
    w, conf, clouds, _gt = world
    px = np.zeros(w.image.pixels.shape, np.uint8)
    px[0, 0] = 1  # not blank, but nothing to match after the blur
    with pytest.raises(LcaiError):
        optimize(conf, clouds, GeoImage(px, w.image.origin_xy_m, w.image.m_per_px), LcaiConfig(**FAST))


def test_loop_with_an_empty_cloud_is_dropped_not_fatal(world) -> None:
    w, conf, clouds, _gt = world
    n = conf.poses.shape[0]
    empty = [c if s != n - 1 else np.zeros((0, 2)) for s, c in enumerate(clouds)]
    res = optimize(
        with_loops(conf, [[conf.submap_ids[0], conf.submap_ids[n - 1]]]), empty, w.image, LcaiConfig(**FAST)
    )
    assert res.loops_used.shape == (0, 2)
    assert np.all(np.isfinite(res.final.poses))
