"""Multi-scan context check of a verified registration (`hiermap.verify`; our addition, not in the thesis).

A single 180° scan of an office door or a corridor crossing registers to another one like it 20–30 m
away (Intel: runs of aliases seen at ~90°, inlier ratio 0.9, RMS 3 cm). Several metres of
surroundings alias far less. So a claim "the current sensor is at T in stored frame j's frame" is
checked once more with a *context* on each side (docs/method-impl.md §5, step 9; opt-in, `context_check`):

* **the local chain** (`chain_step`): each frame is registered to the previous stored frame by
  point-to-plane ICP started at the odometric step (`context_chain_iter` iterations); when fewer
  than 80 % of the points end as inliers, from the step turned by each of `context_chain_starts_rad`
  (0, ±0.3 rad, one batch) and the run with most inliers wins; the odometric step is kept when that
  run has fewer than 50 % inliers or moved more than 1 m / 0.6 rad from it. Dead reckoning alone is
  not enough: over 5 m of travel its heading error is 0.24 rad on Intel (median; the chain's 0.03),
  which smears a 10 m wall by metres;
* **the current context**: the current scan and the stored frames of the last `context_m` of
  travel (causal); **the stored context**: the stored frames within `context_m` of travel of j on
  its own pass, outside the exclusion window; one frame per `context_step_m` of travel, each thinned
  to `context_frame_points`, placed by the chain; the current context is mapped into j's frame by T
  (optionally refined by a point-to-plane ICP of the two contexts, `context_iter`; 0 by default:
  measured no better);
* **the test**: a current-context point violates when at least `context_vote_frac` of the
  stored-context frames that see its bearing (and at least one) saw past it by more than
  `freespace_margin_m` (the free-space test of `hiermap.verify.freespace`, on each frame's polar
  profile); v = violating / seen points. With `context_self_norm` the stored context's own points
  are tested the same way and their ratio (chain error and moving things at that place) is
  subtracted; factor (1 − max(0, v − v_self))^`context_power` (× the context ICP's inlier ratio
  ^`context_ratio_power`, 0 by default).

A 90° alias that fits one scan puts the walls seen on the way in into the free space the other pass
saw; a true match's context lines up. The verifier applies the factor to the refined registrations
lazily (best confidence first, only while one could still win: the same pick as checking all).
"""

from __future__ import annotations

import numpy as np

from hiermap.se2 import compose, compose_one, inverse, relative, transform_points, wrap_angle
from hiermap.verify.batch_icp import icp_batch
from hiermap.verify.config import VerifyConfig
from hiermap.verify.freespace import _bin, erode
from hiermap.verify.store import ScanStore

CHAIN_GOOD_RATIO = 0.8  # a chain ICP from the odometric step with this many inliers needs no other start
CHAIN_MIN_RATIO = 0.5  # a chain ICP with fewer inliers falls back to the odometric step
CHAIN_MAX_DEV_M = 1.0  # ... or one that moved farther than this from it
CHAIN_MAX_DEV_RAD = 0.6
CHAIN_TOL = (5e-3, 1e-3)  # the chain ICP stops once every run moves less than this (m, rad) an iteration


def chain_step(prev_pts: np.ndarray, prev_normals: np.ndarray, cur_pts: np.ndarray, odom_step: np.ndarray,
               cfg: VerifyConfig) -> np.ndarray:
    """(3,) pose of the current sensor in the previous frame's sensor frame (x_m, y_m, theta_rad): the
    odometric step odom_step (3,) refined by point-to-plane ICP of cur_pts (m, 2) onto prev_pts (k, 2)
    (unit normals prev_normals (k, 2)), or odom_step itself when the ICP is not trusted."""
    odom_step = np.asarray(odom_step, np.float64)
    if len(cur_pts) < 10 or len(prev_pts) < 10 or cfg.context_chain_iter <= 0:
        return odom_step
    src = _even(np.asarray(cur_pts, np.float64), cfg.context_chain_points)
    tgt1, nrm1 = np.asarray(prev_pts, np.float64)[None], np.asarray(prev_normals, np.float64)[None]
    p, ratio, rms = icp_batch(src, tgt1, odom_step[None], cfg.context_chain_iter, 0.5, 0.1, nrm1, *CHAIN_TOL)
    b = 0
    if ratio[0] < CHAIN_GOOD_RATIO and len(cfg.context_chain_starts_rad) > 1:  # try the other starts
        starts = np.tile(odom_step, (len(cfg.context_chain_starts_rad), 1))
        starts[:, 2] += np.asarray(cfg.context_chain_starts_rad, np.float64)
        k = len(starts)
        tgt, nrm = np.broadcast_to(tgt1, (k, *tgt1.shape[1:])), np.broadcast_to(nrm1, (k, *nrm1.shape[1:]))
        p, ratio, rms = icp_batch(src, tgt, starts, cfg.context_chain_iter, 0.5, 0.1, nrm, *CHAIN_TOL)
        b = int(np.lexsort((rms, -ratio))[0])  # most inliers, then lowest RMS, then the first start
    dev_m = float(np.hypot(*(p[b, :2] - odom_step[:2])))
    dev_rad = abs(float(wrap_angle(p[b, 2] - odom_step[2])))
    if ratio[b] < CHAIN_MIN_RATIO or dev_m > CHAIN_MAX_DEV_M or dev_rad > CHAIN_MAX_DEV_RAD:
        return odom_step
    return p[b]


def chain_pose(store: ScanStore, cur_pts: np.ndarray, odom_pose: np.ndarray, cfg: VerifyConfig) -> np.ndarray:
    """(3,) local-chain pose of the current frame (points cur_pts (m, 2), dead-reckoned pose odom_pose
    (3,)): the last stored frame's chain pose ∘ the scan-matched step (`chain_step`); the dead-reckoned
    pose when the context check is off or the store is empty."""
    n = len(store)
    if not cfg.context_check or n == 0:
        return np.asarray(odom_pose, np.float64).copy()
    rel = chain_step(store.points_of(n - 1), store.normals_of(n - 1), cur_pts,
                     relative(store.odom_of(n - 1), odom_pose), cfg)
    return compose_one(store.chain_of(n - 1), rel)


def _even(a: np.ndarray, n: int) -> np.ndarray:
    """At most n rows of a at an even stride (all when len(a) <= n)."""
    if len(a) <= n:
        return a
    return a[np.round(np.linspace(0.0, len(a) - 1, n)).astype(np.int64)]


def _sampled(store: ScanStore, lo_m: float, hi_m: float, step_m: float) -> list[int]:
    """Stored indices with travel in [lo_m, hi_m], one per step_m of travel (the first of each)."""
    t = np.asarray(store.travel_array())
    a, b = int(np.searchsorted(t, lo_m, "left")), int(np.searchsorted(t, hi_m, "right"))
    out: list[int] = []
    last = -np.inf
    for k in range(a, b):
        if t[k] - last >= step_m - 1e-9:
            out.append(k)
            last = t[k]
    return out


def _placed(pts: list[np.ndarray], poses: np.ndarray) -> np.ndarray:
    """(sum k_i, 2): every frame's points pts[i] (k_i, 2) moved by its pose poses[i] (3,) (one call)."""
    owner = np.repeat(np.arange(len(pts)), [len(p) for p in pts])
    return transform_points(poses[owner], np.concatenate(pts)[:, None, :])[:, 0, :]


def context_check(store: ScanStore, j: int, T_j: np.ndarray, cur_pts: np.ndarray, cur_chain: np.ndarray,
                  cur_travel_m: float, max_travel_m: float, cfg: VerifyConfig) -> tuple[float, float, float]:
    """(factor, violation ratio v, context inlier ratio q) of the claim "the current sensor is at T_j
    (3,) in stored frame j's frame". cur_pts (m, 2) metres: the current scan (not stored yet);
    cur_chain (3,): its local-chain pose (`chain_step` composed); the current context is the stored
    frames within cfg.context_m of travel before cur_travel_m, the stored context those within
    cfg.context_m of j's travel and at most max_travel_m. Factor 1 (no evidence) when either context
    has no other frame than the matched pair."""
    T_j = np.asarray(T_j, np.float64)
    step = cfg.context_step_m
    cur_ks = [k for k in _sampled(store, cur_travel_m - cfg.context_m, cur_travel_m, step)]
    tj = store.travelled_m[j]
    st_ks = _sampled(store, tj - cfg.context_m, min(tj + cfg.context_m, max_travel_m), step)
    if j not in st_ks:
        st_ks = sorted([*st_ks, j])
    if not cur_ks or len(st_ks) < 2:
        return 1.0, 0.0, 1.0
    fpts = cfg.context_frame_points

    # current context in j's frame: T_j ∘ (chain_cur ⊖ chain_k) for every current-context frame k
    cur_rel = compose(T_j[None], relative(cur_chain, np.stack([store.chain_of(k) for k in cur_ks])))
    src_all = _even(np.concatenate([transform_points(T_j, _even(np.asarray(cur_pts, np.float64), fpts)),
                                    _placed([store.thinned_points_of(k, fpts) for k in cur_ks], cur_rel)]),
                    cfg.context_source_points)
    rel_st = relative(store.chain_of(j), np.stack([store.chain_of(k) for k in st_ks]))  # (S, 3) in j
    if len(src_all) < 10:
        return 1.0, 0.0, 1.0
    moved, q_in = src_all, 1.0
    if cfg.context_iter > 0 or cfg.context_ratio_power > 0:  # register the two contexts (ICP from T_j)
        tgt = _placed([store.points_of(k) for k in st_ks], rel_st)
        nrm = _placed([store.normals_of(k) for k in st_ks], rel_st * np.array([0.0, 0.0, 1.0]))
        sel = _even(np.arange(len(tgt)), cfg.context_target_points)
        p1, ratio, _ = icp_batch(src_all, tgt[sel][None], np.zeros((1, 3)), cfg.context_iter,
                                 cfg.max_corr_m, cfg.context_inlier_m, nrm[sel][None])
        moved, q_in = transform_points(p1[0], src_all), float(ratio[0])
    profs = [(b, store.profile_of(k)) for b, k in enumerate(st_ks)]
    profs = [(b, pr) for b, pr in profs if pr is not None]
    v = 0.0
    if profs:
        er = erode(np.stack([pr for _, pr in profs]))  # (S, bins)
        inv = inverse(rel_st[[b for b, _ in profs]])  # (S, 3): j's frame in each stored frame
        v = _violation(moved, er, inv, cfg)
        if cfg.context_self_norm:  # the stored context's own disagreement (its chain, moving things)
            own = _even(_placed([store.thinned_points_of(k, fpts) for k in st_ks], rel_st),
                        cfg.context_source_points)
            v_self = _violation(own, er, inv, cfg)
            v = max(0.0, v - v_self)
    factor = (1.0 - v) ** cfg.context_power * q_in ** cfg.context_ratio_power
    return float(factor), v, q_in


def _violation(pts: np.ndarray, eroded: np.ndarray, inv: np.ndarray, cfg: VerifyConfig) -> float:
    """Fraction of pts (m, 2) (in j's frame) that lie in the observed free space of the stored frames
    (eroded profiles (S, bins); inv (S, 3): j's frame in each one's), among those some frame sees: a
    point violates when at least cfg.context_vote_frac of the frames that see its bearing (and at least
    one) saw past it by more than the margin; 0 with fewer than 10 seen points."""
    q = transform_points(inv, pts[None])  # (S, m, 2)
    free = np.take_along_axis(eroded, _bin(np.arctan2(q[..., 1], q[..., 0]), eroded.shape[1]), axis=1)
    kn = free > 0
    known = kn.any(axis=0)
    rng = np.hypot(q[..., 0], q[..., 1])
    votes = (kn & (rng < free - cfg.freespace_margin_m)).sum(axis=0)
    viol = (votes >= 1) & (votes >= cfg.context_vote_frac * kn.sum(axis=0))
    return float(viol.sum() / known.sum()) if known.sum() >= 10 else 0.0
