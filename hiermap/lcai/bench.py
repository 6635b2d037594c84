"""Benchmarks of LCAI (thesis §4.5.4 eq 4.54, §4.5.9): GVF time vs image size for every solver,
the whole LCAI on a synthetic 32-submap chain, and GA time vs population × generations × points.
Each function returns rows (dicts) for the CLI to print; wall and CPU seconds are both reported
(CPU time is the honest figure on a shared machine)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from hiermap.lcai.config import LcaiConfig
from hiermap.lcai.configuration import build_configuration, ground_truth_origins
from hiermap.lcai.evaluation import submap_errors
from hiermap.lcai.gvf import gvf_explicit, gvf_sparse
from hiermap.lcai.optimize import optimize
from hiermap.lcai.synthetic import SyntheticWorldConfig, label_by_distance, make_world


def _timed(fn: Callable[[], object]) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def edge_field(n: int, seed: int = 0) -> np.ndarray:
    """A road-network-like edge map (n, n) in [0, 1]: random line segments, blurred."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.zeros((n, n), np.float32)
    for _ in range(max(4, n // 24)):
        a, b = rng.integers(0, n, 2), rng.integers(0, n, 2)
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 1.0, 1)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return (img / img.max()).astype(np.float64)


def gvf_solver_rows(
    f: np.ndarray, name: str = "", explicit_iterations: int = 160, repeat: int = 3, tol: float = 1e-5
) -> list[dict]:
    """Every GVF solver on one edge map f (H, W): best-of-`repeat` wall and CPU seconds, and the
    largest difference to the SuperLU steady state (`dv_max_e6`: max |V − V_splu| × 10⁶ in V's units, f per
    pixel; `dv_rel_ppm`: the same per million of max |V_splu|)."""
    h, w = f.shape
    solvers: list[tuple[str, Callable[[], np.ndarray]]] = [
        ("sparse-gmg", lambda: gvf_sparse(f, 0.2, "gmg", tol)),
        ("sparse-amg", lambda: gvf_sparse(f, 0.2, "amg", tol)),
        ("sparse-splu", lambda: gvf_sparse(f, 0.2, "splu")),
        (f"explicit-{explicit_iterations}", lambda: gvf_explicit(f, 0.2, explicit_iterations)),
    ]
    if h * w > 1024 * 1024:
        solvers = [s for s in solvers if s[0] != "sparse-splu"]
    out: dict[str, np.ndarray] = {}
    rows = []
    for sname, fn in solvers:
        runs = []
        for _ in range(repeat if h * w <= 512 * 512 else 1):
            wall, cpu = time.perf_counter(), time.process_time()
            out[sname] = fn()
            runs.append((time.perf_counter() - wall, time.process_time() - cpu))
        rows.append(
            {
                "size": name or f"{w}x{h}",
                "solver": sname,
                "wall_s": min(r[0] for r in runs),
                "cpu_s": min(r[1] for r in runs),
            }
        )
    ref = out.get("sparse-splu")
    for row in rows:
        if ref is not None:
            d = float(np.abs(out[row["solver"]] - ref).max())
            row["dv_max_e6"] = 1e6 * d  # max |V − V_splu| over pixels and components, × 10⁶
            row["dv_rel_ppm"] = 1e6 * d / float(np.abs(ref).max())  # the same, per million of max |V|
    return rows


def bench_gvf(
    sizes: tuple[int, ...] = (128, 256, 512, 1024), explicit_iterations: int = 160, repeat: int = 3
) -> list[dict]:
    """GVF solvers on a synthetic road-like edge map per size; best of `repeat` runs (wall and CPU
    separately, the timeit convention on a shared machine); each row also has the difference to SuperLU."""
    rows = []
    for n in sizes:
        rows += gvf_solver_rows(edge_field(n), f"{n}x{n}", explicit_iterations, repeat)
    return rows


def world_32(seed: int = 0):
    """Synthetic world cut into ≈32 submaps (the thesis's chain length, §4.5.2)."""
    w = make_world(SyntheticWorldConfig(seed=seed, laps=2))
    length = sum(float(np.hypot(*f.odom_delta[:2])) for f in w.frames) / 32.0
    labels = label_by_distance(w.frames, length)
    conf, clouds = build_configuration(w.frames, labels, start_pose=w.frames[0].gt_pose)
    return w, labels, conf, clouds, ground_truth_origins(w.frames, labels)


def bench_whole(seed: int = 0, cfg: LcaiConfig | None = None) -> dict:
    w, _labels, conf, clouds, gt = world_32(seed)
    t = time.process_time()
    res = optimize(conf, clouds, w.image, cfg or LcaiConfig())
    cpu = time.process_time() - t
    rms, _ = submap_errors(res.final.poses, gt)
    rms0, _ = submap_errors(conf.poses, gt)
    return {
        "submaps": int(conf.poses.shape[0]),
        "image": "x".join(map(str, w.image.pixels.shape[:2])),
        **{f"{k}_s": v for k, v in res.seconds.items()},
        "cpu_s": cpu,
        "generations": res.ga_generations,
        "snake_iterations": res.snake_iterations,
        "rms_odometry_m": rms0,
        "rms_lcai_m": rms,
        "rms_lcai_px": rms / w.image.m_per_px,
    }


def bench_ga_growth(seed: int = 0) -> list[dict]:
    """GA seconds for population × generations × points (eq 4.54): fixed generations, no early stop.
    CPU seconds include the (small, constant) preparation of the energy model."""
    w, _labels, conf, clouds, _gt = world_32(seed)
    rows = []
    for pop, gens, pts in (
        (50, 50, 48),
        (150, 50, 48),
        (300, 50, 48),
        (150, 100, 48),
        (150, 200, 48),
        (150, 50, 24),
        (150, 50, 96),
    ):
        cfg = LcaiConfig(
            population=pop, generations=gens, n_points=pts, converge_generations=10_000, stages="ga"
        )
        t = time.process_time()
        res = optimize(conf, clouds, w.image, cfg)
        cpu = time.process_time() - t
        ops = pop * gens * pts * conf.poses.shape[0]
        rows.append(
            {
                "population": pop,
                "generations": gens,
                "points": pts,
                "ga_wall_s": res.seconds["ga"],
                "cpu_s": cpu,
                "ns_per_point_cpu": 1e9 * cpu / ops,
            }
        )
    return rows
