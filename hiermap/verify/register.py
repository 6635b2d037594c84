"""Scan-to-scans registration with a verification score (2D point-to-point ICP, `batch_icp`).

`register_best(src, targets, cfg)` registers the current scan to each of a few stored scans:
a coarse ICP of `coarse_iter` iterations runs from every initial rotation in `init_rotations_rad`
against every target at once (a revisit faces within 1 rad of the old pass and a single start misses
the larger turns), then only the best (target, start) pair by (inlier ratio, −RMS) is refined with
`refine_iter` more iterations. The score is `inlier_ratio / max(rms_m, rms_floor_m)`, the same as
the hist_icp peer's (`hiermap.peers.icp`). The pose is that of the current sensor in the stored
scan's sensor frame (x_m, y_m, theta_rad): it maps the current scan's points onto the stored scan.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from hiermap.se2 import wrap_angle
from hiermap.verify.batch_icp import NearestTarget, icp_batch, pad_targets
from hiermap.verify.config import VerifyConfig


@dataclass(frozen=True)
class Registration:
    """index: which target; pose: (3,) x_m, y_m, theta_rad of the source sensor in that target's frame."""

    index: int
    pose: np.ndarray
    inlier_ratio: float
    rms_m: float
    score: float
    constraint: float = 1.0  # translation_constraint of the inliers (1 when not computed)
    spread_m: float = 0.0  # RMS distance of the inlier source points from their centroid, metres


def register_best(src: np.ndarray, targets: Sequence[np.ndarray], cfg: VerifyConfig,
                  target_normals: Sequence[np.ndarray] | None = None) -> Registration | None:
    """Best registration of src (m, 2) metres over targets [(k_i, 2)] (with their unit normals
    [(k_i, 2)], zero rows = none, for point-to-plane ICP when cfg.icp == "plane"); None when no target
    has >= 3 points or src has < 3 points (nothing to verify)."""
    regs = register_top(src, targets, cfg, target_normals, 1)
    return regs[0] if regs else None


def register_top(src: np.ndarray, targets: Sequence[np.ndarray], cfg: VerifyConfig,
                 target_normals: Sequence[np.ndarray] | None = None, n: int = 1,
                 init_theta_rad: np.ndarray | None = None, init_xy_m: np.ndarray | None = None,
                 also_refine: Sequence[int] = ()) -> list[Registration]:
    """Like `register_best`, but refines the best start of each of the n best distinct targets (ranked
    by the coarse pass's inlier ratio, then RMS) and returns their registrations in that order (empty
    when nothing can be verified). init_theta_rad: (len(targets), s) initial rotations of the coarse
    runs per target, radians (see `initial_rotations`; NaN: no run from that start, a target without a
    finite start is not registered); None: cfg.init_rotations_rad for every target. init_xy_m:
    (len(targets), 2) initial translation of every coarse run per target, metres (a predicted pose);
    None: zero. also_refine: target indices of which the best one (by the same ranking) is refined
    too when none of them is among the n (appended last)."""
    if len(src) < 3:
        return []
    if init_theta_rad is None:
        init_theta_rad = np.broadcast_to(np.asarray(cfg.init_rotations_rad, np.float64),
                                         (len(targets), len(cfg.init_rotations_rad)))
    starts_all = np.asarray(init_theta_rad, np.float64)
    if starts_all.shape[:1] != (len(targets),) or starts_all.ndim != 2 or starts_all.shape[1] < 1:
        raise ValueError(f"init_theta_rad must be (n_targets={len(targets)}, s >= 1), got shape "
                         f"{starts_all.shape}")
    usable = [i for i, t in enumerate(targets) if len(t) >= 3 and np.isfinite(starts_all[i]).any()]
    if not usable:
        return []
    starts = starts_all[usable]  # (n_usable, s); NaN: no run from that start
    run_k, run_j = np.nonzero(np.isfinite(starts))  # one coarse run per finite start, target-major
    tgt = pad_targets([targets[i] for i in usable])
    tgt_rep = tgt[run_k]  # (n_runs, k, 2)
    nrm_rep = None
    if cfg.icp == "plane":
        nrm = [target_normals[i] if target_normals is not None else normals(targets[i])[0] for i in usable]
        nrm_rep = pad_targets(nrm, 0.0)[run_k]
    pose0 = np.zeros((len(tgt_rep), 3))
    pose0[:, 2] = starts[run_k, run_j]
    if init_xy_m is not None:
        pose0[:, :2] = np.asarray(init_xy_m, np.float64)[usable][run_k]
    coarse_src = src
    if cfg.coarse_source_points and len(src) > cfg.coarse_source_points:
        coarse_src = src[np.round(np.linspace(0.0, len(src) - 1, cfg.coarse_source_points)).astype(np.int64)]
    it_tgt, it_nrm, fin_tgt, fin_nrm = tgt_rep, nrm_rep, None, None
    if cfg.coarse_target_points and tgt.shape[1] > cfg.coarse_target_points:
        kept = [thin(len(targets[i]), cfg.coarse_target_points) for i in usable]
        it_tgt = pad_targets([targets[i][j] for i, j in zip(usable, kept, strict=True)])[run_k]
        if nrm_rep is not None:
            it_nrm = pad_targets([n_[j] for n_, j in zip(nrm, kept, strict=True)], 0.0)[run_k]
        fin_tgt, fin_nrm = tgt_rep, nrm_rep
    pose, ratio, rms = icp_batch(coarse_src, it_tgt, pose0, cfg.coarse_iter, cfg.max_corr_m, cfg.inlier_m,
                                 it_nrm, prune_after=cfg.coarse_prune_iter, prune_keep=cfg.coarse_prune_keep,
                                 final_tgt=fin_tgt, final_normals=fin_nrm)
    order = np.lexsort((rms, -ratio))  # best ratio, then lowest RMS, then lowest index (stable)
    picked: list[int] = []
    seen: set[int] = set()
    for b in order:
        k = int(run_k[b])
        if k not in seen:
            seen.add(k)
            picked.append(int(b))
            if len(picked) >= n:
                break
    extra = {usable.index(i) for i in also_refine if i in usable}
    if extra and not extra & seen:
        picked.append(int(next(b for b in order if int(run_k[b]) in extra)))
    out = []
    for b in picked:
        if cfg.refine_iter > 0 or coarse_src is not src:
            p1, r1, s1 = icp_batch(src, tgt_rep[b: b + 1], pose[b: b + 1], cfg.refine_iter, cfg.max_corr_m,
                                   cfg.inlier_m, None if nrm_rep is None else nrm_rep[b: b + 1])
            pose_b, ratio_b, rms_b = p1[0], float(r1[0]), float(s1[0])
        else:
            pose_b, ratio_b, rms_b = pose[b], float(ratio[b]), float(rms[b])
        score = ratio_b / max(rms_b, cfg.rms_floor_m) if ratio_b > 0 and np.isfinite(rms_b) else 0.0
        constraint, spread = 1.0, 0.0
        k = int(run_k[b])
        if (cfg.constraint_power > 0 or cfg.spread_power > 0) and score > 0:
            tn = target_normals[usable[k]] if target_normals is not None else normals(targets[usable[k]])[0]
            constraint, spread = inlier_geometry(src, targets[usable[k]], tn, pose_b, cfg.inlier_m)
            score *= constraint ** cfg.constraint_power
            score *= min(1.0, spread / cfg.spread_ref_m) ** cfg.spread_power
        out.append(Registration(usable[k], pose_b, ratio_b, rms_b if np.isfinite(rms_b) else 0.0,
                                float(score), float(constraint), float(spread)))
    return out


@lru_cache(maxsize=64)
def thin(k: int, n: int) -> np.ndarray:
    """Indices of n points at an even stride over k ordered points (all k when k <= n); cached (the
    stored scans mostly have the same k), read-only."""
    out = np.arange(k) if k <= n else np.round(np.linspace(0.0, k - 1, n)).astype(np.int64)
    out.flags.writeable = False
    return out


def initial_rotations(rel_heading_rad: np.ndarray, cfg: VerifyConfig) -> np.ndarray:
    """(n, s) initial rotations of the coarse ICP per target from the odometric heading change
    rel_heading_rad (n,) radians (current heading − stored frame's heading), by cfg.init_heading:
    zero: cfg.init_rotations_rad; odom: those as offsets from rel_heading_rad (wrapped to [−π, π));
    odom_zero: odom's starts plus 0."""
    rel = np.asarray(rel_heading_rad, np.float64).reshape(-1, 1)
    offs = np.asarray(cfg.init_rotations_rad, np.float64)[None, :]
    if cfg.init_heading == "zero":
        return np.broadcast_to(offs, (len(rel), offs.shape[1])).copy()
    out = wrap_angle(rel + offs)
    if cfg.init_heading == "odom_zero":
        out = np.concatenate([out, np.zeros((len(rel), 1))], axis=1)
    return out


def normals(pts: np.ndarray, max_gap_m: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (k, 2) of an ordered scan's points (k, 2) from the chord between each point's two
    neighbours (zero rows where invalid), and a (k,) bool validity (chord shorter than max_gap_m: no
    depth jump)."""
    k = len(pts)
    if k < 3:
        return np.zeros((k, 2)), np.zeros(k, bool)
    prev = np.concatenate([pts[:1], pts[:-2], pts[-2:-1]])
    nxt = np.concatenate([pts[1:2], pts[2:], pts[-1:]])
    t = nxt - prev
    length = np.hypot(t[:, 0], t[:, 1])
    ok = (length > 1e-9) & (length < max_gap_m)
    n = np.column_stack([-t[:, 1], t[:, 0]]) / np.where(ok, length, 1.0)[:, None]
    return np.where(ok[:, None], n, 0.0), ok


def translation_constraint(src: np.ndarray, target: np.ndarray, target_normals: np.ndarray, pose: np.ndarray,
                           inlier_m: float) -> float:
    """How well the inlier pairs pin down translation, in [0, 1]: λmin/λmax of Σ n nᵀ over the target
    normals n at the inliers' matches (0: all surfaces parallel, e.g. a featureless corridor, where ICP
    slides; 1: surfaces in every direction). src (m, 2), target (k, 2) metres, target_normals (k, 2)
    unit (zero rows: none), pose (3,) of the source in the target frame."""
    return inlier_geometry(src, target, target_normals, pose, inlier_m)[0]


def inlier_geometry(src: np.ndarray, target: np.ndarray, target_normals: np.ndarray, pose: np.ndarray,
                    inlier_m: float) -> tuple[float, float]:
    """(translation_constraint, spread_m) of the inliers (source points within inlier_m of a target
    point after `pose`): spread_m is their RMS distance from their centroid, metres — the extent of
    the matched structure (a registration of 1.5 m of a corner says little about the place, however
    small its RMS). Arguments as `translation_constraint`."""
    near = NearestTarget(target[None], len(src))
    z = (np.cos(pose[2]) + 1j * np.sin(pose[2])) * (src[:, 0] + 1j * src[:, 1]) + (pose[0] + 1j * pose[1])
    _, d2, flat = near(z[None])
    inl = d2[0] <= inlier_m * inlier_m
    zi = z[inl]
    spread = float(np.sqrt(np.mean(np.abs(zi - zi.mean()) ** 2))) if len(zi) > 1 else 0.0
    nn = target_normals[flat[0]]
    use = inl & (np.abs(nn).sum(axis=1) > 0)
    if use.sum() < 3:
        return 0.0, spread
    nn = nn[use]
    ev = np.linalg.eigvalsh(nn.T @ nn)
    c = float(min(max(ev[0] / ev[1], 0.0), 1.0)) if ev[1] > 0 else 0.0  # eigvalsh may give -1e-17
    return c, spread
