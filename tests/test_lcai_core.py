"""LCAI core: pose algebra identities, configuration from odometry, image georeference, GVF solvers
(explicit, geometric multigrid, pyamg AMG, SuperLU: synthetic and real edge maps, bad input)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from hiermap.lcai.config import ConfigurationConfig, LcaiConfig, LcaiError
from hiermap.lcai.configuration import build_configuration, dead_reckon, ground_truth_origins
from hiermap.lcai.gvf import _grid_laplacian, gvf, gvf_explicit, gvf_sparse
from hiermap.lcai.image import bilinear, edge_map, pixel_to_world, world_to_pixel
from hiermap.lcai.multigrid import GridMultigrid, grid_operator, interpolation_1d
from hiermap.lcai.synthetic import label_by_distance
from hiermap.se2 import chain, compose, inverse, relative, transform_points, unchain, wrap_angle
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
    gmg = gvf_sparse(f, 0.2, "gmg", tol=1e-10)
    direct = gvf_sparse(f, 0.2, "splu")
    expl = gvf_explicit(f, 0.2, iterations=6000, dt=1.0)
    scale = np.abs(direct).max()
    assert np.abs(amg - direct).max() < 1e-6 * scale
    assert np.abs(gmg - direct).max() < 1e-6 * scale
    assert np.abs(expl - direct).max() < 1e-3 * scale
    few = gvf_explicit(f, 0.2, iterations=20)
    assert np.abs(few - direct).max() > 1e-2 * scale  # the solvers are not trivially equal
    # the field points towards the edges from afar (capture range): at (row 25, col 3) it points up/right
    v = direct[25, 3]
    assert v[1] < 0 or v[0] > 0


REC = Path(__file__).resolve().parents[1] / "recordings"


def _rel_residual(f: np.ndarray, V: np.ndarray, mu: float = 0.2) -> float:
    """‖b − AV‖ / ‖b‖ of the GVF steady state, both components, with the independent kron Laplacian."""
    fv, fu = np.gradient(f)
    c = (fu * fu + fv * fv).reshape(-1)
    h, w = f.shape
    A = _grid_laplacian(h, w) * mu
    A.setdiag(A.diagonal() + c)
    b = np.stack([c * fu.reshape(-1), c * fv.reshape(-1)], axis=1)
    return float(np.linalg.norm(b - A @ V.reshape(-1, 2)) / np.linalg.norm(b))


def test_grid_operator_and_interpolation() -> None:
    rng = np.random.default_rng(7)
    for h, w in ((1, 7), (5, 1), (6, 9), (13, 8)):
        c = rng.random((h, w))
        dense = np.diag(c.reshape(-1)) + 0.3 * _grid_laplacian(h, w).toarray()
        assert np.allclose(grid_operator(c, 0.3).toarray(), dense)
    for n in (1, 2, 7, 8):
        P = interpolation_1d(n).toarray()
        assert P.shape == (n, (n + 1) // 2)
        assert np.allclose(P.sum(axis=1), 1.0)  # constants are interpolated exactly
        assert np.allclose(P[::2], np.eye((n + 1) // 2)[: P[::2].shape[0]])  # coarse nodes are injected


def test_gvf_multigrid_matches_direct_on_synthetic_maps() -> None:
    """Odd and even, non-square shapes; at the default tolerance and at a tight one; both smoothers."""
    from hiermap.lcai.bench import edge_field

    for f in (edge_field(96)[:, :-5], edge_field(129, seed=3)):
        direct = gvf_sparse(f, 0.2, "splu")
        scale = np.abs(direct).max()
        tight = gvf_sparse(f, 0.2, "gmg", tol=1e-10)
        assert np.abs(tight - direct).max() < 1e-7 * scale
        default = gvf(f, 0.2)  # solver "sparse" = gmg at tol 1e-5
        assert _rel_residual(f, default) <= 1e-5
        assert np.abs(default - direct).max() < 1e-3 * scale
        fu, fv = np.gradient(f)[::-1]
        c = fu * fu + fv * fv
        mg = GridMultigrid(grid_operator(c, 0.2), f.shape, smoother="jacobi")  # the no-pyamg path
        x, its, rel = mg.solve((c * fu).reshape(-1), 1e-8)
        assert rel <= 1e-8 and its <= 20
        assert np.abs(x - direct[..., 0].reshape(-1)).max() < 1e-5 * scale


def _real_edge_maps() -> dict[str, np.ndarray]:
    from hiermap.lcai.legend import resolve_edge_method
    from hiermap.lcai.render import render_reference
    from schemas.recording import read_frames, read_images

    cfg = LcaiConfig()
    images = {
        "jungle": read_images(REC / "jungle.mcap")[-1],
        "monaco": read_images(REC / "monaco.mcap")[-1],
        "aces": render_reference(read_frames(REC / "aces.mcap"), 0.2),
    }
    out = {}
    for name, im in images.items():
        method, band = resolve_edge_method(im, cfg.edge_method, cfg.structure_gray, "gradient")
        out[name] = edge_map(im, method, cfg.blur_px, band)[1]  # as optimize() builds f for the GVF
    return out


@pytest.mark.skipif(not (REC / "monaco.mcap").exists(), reason="bundled recordings missing")
def test_gvf_multigrid_matches_direct_on_real_edge_maps() -> None:
    """The recordings' own images (jungle photo-like render, Monaco facade map, ACES scan render):
    |∇f|² jumps by orders of magnitude between edges and flat ground. A 200 × 170 window of each
    (SuperLU on the full 1261² Monaco map takes ~40 s; docs/lcai.md lists the full-size figures)."""
    for name, f in _real_edge_maps().items():
        h, w = f.shape
        win = f[h // 2 - 100 : h // 2 + 100, w // 2 - 85 : w // 2 + 85]
        fu, fv = np.gradient(win)[::-1]
        c = fu * fu + fv * fv
        assert np.median(c) < 1e-3 * c.max(), name  # the coefficient jumps: most pixels are near-flat
        direct = gvf_sparse(win, 0.2, "splu")
        gmg = gvf_sparse(win, 0.2, "gmg")
        assert _rel_residual(win, gmg) <= 1e-5, name
        assert np.abs(gmg - direct).max() < 1e-3 * np.abs(direct).max(), name


def test_bench_gvf_rows_time_every_solver_against_splu() -> None:
    from hiermap.lcai.bench import bench_gvf

    rows = bench_gvf((48,), explicit_iterations=20, repeat=1)
    by = {r["solver"]: r for r in rows}
    assert set(by) == {"sparse-gmg", "sparse-amg", "sparse-splu", "explicit-20"}
    assert all(r["cpu_s"] >= 0 and r["size"] == "48x48" for r in rows)
    assert by["sparse-splu"]["dv_rel_ppm"] == 0.0
    assert by["sparse-gmg"]["dv_rel_ppm"] < 1e3 and by["sparse-amg"]["dv_rel_ppm"] < 1e3
    assert by["explicit-20"]["dv_rel_ppm"] > 1e4  # 20 explicit steps are far from the steady state


def test_gvf_bad_input_names_the_field() -> None:
    f = np.zeros((20, 20))
    f[10, 5:15] = 1.0
    with pytest.raises(LcaiError, match="flat"):
        gvf_sparse(np.zeros((20, 20)))
    bad = f.copy()
    bad[3, 3] = np.nan
    for call, match in (
        (lambda: gvf_sparse(bad), "non-finite"),
        (lambda: gvf_explicit(bad), "non-finite"),
        (lambda: gvf_sparse(np.ones(20)), "2-D"),
        (lambda: gvf_sparse(f.astype(complex)), "dtype"),
        (lambda: gvf_sparse(f, mu=0.0), "mu"),
        (lambda: gvf_sparse(f, mu=float("nan")), "mu"),
        (lambda: gvf_sparse(f, method="cholmod"), "method"),
        (lambda: gvf_sparse(f, tol=0.0), "tol"),
        (lambda: gvf(f, solver="fast"), "gvf_solver"),
        (lambda: GridMultigrid(grid_operator(f, 0.2), (20, 21)), "shape"),
        (lambda: GridMultigrid(grid_operator(f, 0.2), (20, 20), smoother="sor"), "smoother"),
        (lambda: GridMultigrid(grid_operator(np.zeros((20, 20)), 0.2), (20, 20)), "positive definite"),
        (lambda: GridMultigrid(grid_operator(f, 0.2), (20, 20)).solve(np.ones(400), 1e-14, 1), "maxiter"),
    ):
        with pytest.raises(LcaiError, match=match):
            call()
    with pytest.raises(ValueError):
        LcaiConfig(gvf_solver="fast")
    assert np.allclose(gvf(f, solver="amg"), gvf(f, solver="splu"), atol=1e-4)


def test_configuration_bad_labels() -> None:
    from hiermap.lcai.config import LcaiError

    rng = np.random.default_rng(5)
    frames = _straight_frames(10, 0.5, 0.0, rng)
    labels = label_by_distance(frames, 1.0)
    with pytest.raises(LcaiError, match="labels"):
        build_configuration(frames, labels[:-1])
    with pytest.raises(LcaiError, match="decreases"):
        build_configuration(frames, labels[::-1])
