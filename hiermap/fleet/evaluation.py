"""Evaluation of cross-vehicle relocalization: method.md §7 adapted to two vehicles.

Query frames are vehicle B's (UGV 2), the map is vehicle A's (UGV 1); both ground truths are in the
same world frame. For query frame t and radius r:

* candidates: every frame of A (no exclusion window: A's map is not B's own recent past); with
  `timing="live"` only the A frames already recorded when t was taken (A's stamp ≤ t's stamp);
* near set: candidates j with ‖p_j − p_t‖ ≤ r and |wrap(θ_j − θ_t)| ≤ 1 rad; t is a ground-truth
  revisit when its near set is not empty;
* a claim (the named A node, confidence swept) is a true positive when that node holds a frame of
  t's near set; every other claim is a false positive (`hiermap.eval.scoring.pr_curve`).

Ours: `CrossVehicleLocalizer` fed with A's map state — `timing="final"`: A's final model and all
labels (and frames, for the geometric verification) before B's first frame; `timing="live"`: as
published over time (A's frames, labels and models up to B's current stamp, the two runs starting
together). Peer: the single-scan nearest A frame in A's
final eigenspace (score −distance; with "live" only among A's frames recorded by then), scored at
node level (its node) and at frame level.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hiermap.errors import InputError
from hiermap.eval.groundtruth import gt_poses
from hiermap.eval.scoring import PRCurve, pr_curve
from hiermap.fleet.config import CrossLocConfig
from hiermap.fleet.localizer import CrossVehicleLocalizer
from hiermap.se2 import wrap_angle
from hiermap.types import Belief, Frame, LoopEvent, StepOutput, Verification

TIMINGS = ("final", "live")


def cross_near(query_poses: np.ndarray, map_poses: np.ndarray, radius_m: float, heading_tol_rad: float = 1.0,
               n_available: np.ndarray | None = None) -> np.ndarray:
    """(n_q, n_map) bool near sets; n_available (n_q,): only map frames j < n_available[t] count."""
    q, mp = np.asarray(query_poses, float), np.asarray(map_poses, float)
    if q.ndim != 2 or q.shape[1] != 3 or mp.ndim != 2 or mp.shape[1] != 3:
        raise InputError(f"poses must be (n, 3), got {q.shape} and {mp.shape}")
    if not radius_m > 0:
        raise InputError(f"radius_m must be > 0, got {radius_m}")
    d = np.hypot(q[:, None, 0] - mp[None, :, 0], q[:, None, 1] - mp[None, :, 1])
    near = (d <= radius_m) & (np.abs(wrap_angle(q[:, None, 2] - mp[None, :, 2])) <= heading_tol_rad)
    if n_available is not None:
        near &= np.arange(len(mp))[None, :] < np.asarray(n_available)[:, None]
    return near


def node_correct(near: np.ndarray, target: np.ndarray, map_nodes: np.ndarray) -> np.ndarray:
    """(n_q,) bool: the named map node target[t] (−1: none) holds a frame of t's near set."""
    out = np.zeros(len(target), bool)
    for t in np.flatnonzero(target >= 0):
        out[t] = bool(near[t, map_nodes == target[t]].any())
    return out


def frame_correct(near: np.ndarray, target: np.ndarray) -> np.ndarray:
    rows = np.flatnonzero(target >= 0)
    out = np.zeros(len(target), bool)
    out[rows] = near[rows, target[rows]]
    return out


@dataclass(frozen=True)
class CrossRun:
    """Ours over B's frames: beliefs (node ids of A), events, and what A's map held per frame."""

    beliefs: list[Belief]
    events: list[LoopEvent]
    n_map_frames: np.ndarray  # (n_b,) A frames whose labels were fed before B's frame t
    verifications: list[Verification] = field(default_factory=list)  # per B frame (empty: verify off)


def run_cross(map_out: Sequence[StepOutput], map_frames: Sequence[Frame], query_out: Sequence[StepOutput],
              query_frames: Sequence[Frame], map_vehicle: str, cfg: CrossLocConfig = CrossLocConfig(),
              pipeline_cfg: object | None = None, timing: str = "final") -> CrossRun:
    """Run `CrossVehicleLocalizer` over B's frames against A's published map state."""
    from hiermap.pipeline import PipelineConfig

    if timing not in TIMINGS:
        raise InputError(f"timing must be one of {TIMINGS}, got {timing!r}")
    pc = pipeline_cfg if pipeline_cfg is not None else PipelineConfig()
    loc = CrossVehicleLocalizer(cfg, pc.eigenspace, pc.alignment)  # type: ignore[attr-defined]
    stamps_a = np.array([f.stamp_s for f in map_frames])
    fed = 0
    beliefs, events, avail = [], [], []
    verifications: list[Verification] = []
    for frame, out in zip(query_frames, query_out, strict=True):
        upto = len(map_out) if timing == "final" else int(np.searchsorted(stamps_a, frame.stamp_s, "right"))
        while fed < upto:
            o = map_out[fed]
            loc.update_foreign_map(map_vehicle, o.model, [o.label], [map_frames[fed]])
            fed += 1
        b, ev = loc.step(frame, out.label)
        beliefs.append(b)
        events.extend(ev)
        avail.append(fed)
        if loc.last_verification is not None:
            verifications.append(loc.last_verification)
    return CrossRun(beliefs, events, np.asarray(avail, np.int64), verifications)


def nearest_frame_peer(map_frames: Sequence[Frame], query_frames: Sequence[Frame], model: object,
                       pipeline_cfg: object | None = None,
                       n_available: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Single-scan peer: (target (n_b,) nearest A frame in A's final eigenspace, score = −distance).

    n_available (n_b,): only A frames j < n_available[t] may be named (−1 / −inf when none)."""
    from hiermap.eval.ours import reproject

    wa = reproject(map_frames, model, pipeline_cfg)  # type: ignore[arg-type]
    wb = reproject(query_frames, model, pipeline_cfg)  # type: ignore[arg-type]
    target = np.empty(len(wb), np.int64)
    score = np.empty(len(wb))
    sq_a = np.sum(wa**2, axis=1)
    for i0 in range(0, len(wb), 512):
        blk = wb[i0: i0 + 512]
        d2 = sq_a[None, :] - 2.0 * blk @ wa.T + np.sum(blk**2, axis=1)[:, None]
        if n_available is not None:
            d2[np.arange(len(wa))[None, :] >= n_available[i0: i0 + 512, None]] = np.inf
        j = np.argmin(d2, axis=1)
        best = d2[np.arange(len(blk)), j]
        target[i0: i0 + 512] = np.where(np.isfinite(best), j, -1)
        score[i0: i0 + 512] = np.where(np.isfinite(best), -np.sqrt(np.maximum(best, 0.0)), -np.inf)
    return target, score


def score(target: np.ndarray, conf: np.ndarray, correct: np.ndarray, near: np.ndarray) -> PRCurve:
    return pr_curve(conf, target >= 0, correct, int(near.any(axis=1).sum()))


def evaluate_fleet(map_frames: Sequence[Frame], query_frames: Sequence[Frame], map_vehicle: str = "ugv1",
                   cfg: CrossLocConfig = CrossLocConfig(), pipeline_cfg: object | None = None,
                   radii_m: Sequence[float] = (3.0, 5.0), timing: str = "final",
                   map_out: Sequence[StepOutput] | None = None,
                   query_out: Sequence[StepOutput] | None = None) -> dict:
    """Both vehicles through the pipeline, B against A's map; scores per radius (JSON-ready dict)."""
    from hiermap.pipeline import PipelineConfig, run_batch

    pc = pipeline_cfg if pipeline_cfg is not None else PipelineConfig()
    if map_out is None:
        map_out = run_batch(map_frames, pc)  # type: ignore[arg-type]
    if query_out is None:
        query_out = run_batch(query_frames, pc)  # type: ignore[arg-type]
    if len(map_out) != len(map_frames) or len(query_out) != len(query_frames):
        raise InputError("every frame needs a pipeline output (drop rejected frames before evaluating)")
    models = [o.model for o in map_out if o.model is not None]
    if not models:
        raise InputError(f"{map_vehicle}'s run never rebuilt its eigenspace (too short: no submap completed)")
    run = run_cross(map_out, map_frames, query_out, query_frames, map_vehicle, cfg, pc, timing)
    pa, pb = gt_poses(map_frames), gt_poses(query_frames)
    nodes_a = np.array([o.label.node_id for o in map_out], np.int64)
    ours_t = np.array([b.node_id if b.relocalized else -1 for b in run.beliefs], np.int64)
    ours_c = np.array([b.confidence for b in run.beliefs])
    avail = run.n_map_frames if timing == "live" else None
    peer_t, peer_s = nearest_frame_peer(map_frames, query_frames, models[-1], pc, avail)
    peer_node = np.where(peer_t >= 0, nodes_a[np.maximum(peer_t, 0)], -1)
    result: dict = {"timing": timing, "n_map_frames": len(map_frames), "n_query_frames": len(query_frames),
                    "n_map_nodes": int(nodes_a.max()) + 1, "map_model_version": int(models[-1].version),
                    "events": {k: sum(e.kind == k for e in run.events) for k in ("opened", "confirmed",
                                                                               "rejected")},
                    "radii": {}}
    confirmed = [e for e in run.events if e.kind == "confirmed"]
    for r in radii_m:
        near = cross_near(pb, pa, r, 1.0, avail)
        idx = {f.seq: i for i, f in enumerate(query_frames)}
        ok_conf = sum(bool(node_correct(near[[idx[e.seq]]], np.array([e.matched_node]), nodes_a)[0])
                      for e in confirmed)
        curves = {"ours": score(ours_t, ours_c, node_correct(near, ours_t, nodes_a), near),
                  "eigen_nn_node": score(peer_node, peer_s, node_correct(near, peer_node, nodes_a), near),
                  "eigen_nn_frame": score(peer_t, peer_s, frame_correct(near, peer_t), near)}
        result["radii"][f"{r:g}"] = {
            "n_revisits": int(near.any(axis=1).sum()),
            "confirmed_correct": int(ok_conf), "confirmed": len(confirmed),
            **{name: {**c.summary(), "precision": c.precision.round(4).tolist(),
                      "recall": c.recall.round(4).tolist()} for name, c in curves.items()}}
    return result
