"""Scoring and pick of the refined registrations (`hiermap.verify`; not in the thesis).

Each refined registration's ICP score (inlier ratio / RMS × corridor × spread factors,
`hiermap.verify.register`) is multiplied by the free-space consistency of the two scans
(`hiermap.verify.freespace`, docs/method-impl.md §5 step 5), the heading factor and, with drift
tracking, the position factor (`hiermap.verify.factors`, steps 5 and 8), then by the prior of the
named node (`confidence`: the filter's posterior, floored for global and propagated candidates, or
the filter's confidence). The highest such confidence wins (first wins ties); the multi-scan context
factor (`hiermap.verify.context`, ≤ 1) is applied lazily, best confidence first, only to the
registrations that could still win: the same pick as checking all of them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hiermap.types import Belief
from hiermap.verify.context import context_check
from hiermap.verify.factors import Query, heading_factor, position_factor
from hiermap.verify.freespace import erode, freespace_scored
from hiermap.verify.register import Registration


def pick(q: Query, regs: list[Registration], idx: list[int], owner: list[tuple[int, float]],
         pts: np.ndarray, belief: Belief) -> tuple[Registration | None, float, float]:
    """(the best registration with its score times the free-space, heading, position and context
    factors when on; its verified confidence; that confidence without the drift model's factors and
    without the context factor, which the drift model is offered), or (None, −1, 0) without
    registrations. regs index into idx (stored frames) and owner ((node, prior) per candidate);
    pts (m, 2): the current scan's points, metres."""
    cfg = q.cfg
    store = q.store
    cur_er = erode(q.profile) if q.profile is not None else None
    scored: list[tuple[float, float, float]] = []  # (score, plain score, prior) before the context factor
    for reg in regs:
        i = idx[reg.index]
        score = reg.score if cur_er is None else freespace_scored(
            reg.score, pts, cur_er, store.points_of(i), store.profile_of(i), reg.pose,
            cfg.freespace_margin_m, cfg.freespace_power)
        plain = score  # without the drift model's factors (what the drift model is offered)
        if cfg.heading_check and score > 0:
            f_used, f_raw = heading_factor(q, idx[reg.index], float(reg.pose[2]))
            score, plain = score * f_used, score * f_raw
        if q.codom is not None and cfg.drift_position_check and score > 0 and len(q.codom):
            score *= position_factor(q, idx[reg.index], reg.pose)
        prior = 1.0
        if cfg.confidence == "score_x_prob":
            prior = owner[reg.index][1]
        elif cfg.confidence == "score_x_conf":
            prior = float(belief.confidence)
        scored.append((score, plain, prior))
    confs = [score * prior for score, _, prior in scored]  # verified confidence before the context factor
    best, best_k, best_conf, plain_conf = None, -1, -1.0, 0.0
    for k in sorted(range(len(regs)), key=lambda k: -confs[k]):  # stable: first wins ties
        score, plain, prior = scored[k]
        conf = confs[k]
        if conf < best_conf or (conf == best_conf and k > best_k):
            continue  # cannot win: the context factor only lowers it
        f = 1.0
        if cfg.context_check and conf > 0 and conf >= cfg.context_min_conf:
            f = context_check(store, idx[regs[k].index], regs[k].pose, pts, q.chain, q.travel_m,
                              q.max_travel_m, cfg)[0]
        if conf * f > best_conf or (conf * f == best_conf and k < best_k):
            best, best_k, best_conf = replace(regs[k], score=float(score * f)), k, conf * f
            plain_conf = plain * prior  # the drift model learns from the geometry, not the context
    return best, float(best_conf), plain_conf
