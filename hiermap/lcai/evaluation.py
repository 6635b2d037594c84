"""Evaluation of LCAI against its peers on one run with ground truth (thesis §4.5.5–4.5.7, eq 4.56).

Methods (same configuration, clouds, loops and image for all): `odometry` (the raw chain),
`mapping_only` (gtsam pose graph, §4.5.6), `kummerle` (pose graph + image registration priors),
`appearance_only` (LCAI with ε = 0, §4.5.5), `lcai_ga` (GA only), `lcai` (GA + snake, §4.5.7).
Accuracy: RMS distance of the submap origins to ground truth (eq 4.56; s = 1 … N_m−1 as in the
thesis, i.e. the anchored first submap is left out) and the per-submap error (Fig 4.24).

Loop pairs (**decision**): when the caller has none (e.g. from the recording's confirmed loop
events), they come from ground-truth revisits: submap j revisits submap i (j ≥ i + 2) when at least
`loop_min_share` of j's frames lie within `loop_radius_m` and 1 rad of a frame of i; each revisiting
submap keeps its best-overlapping i. Only the pairing uses ground truth: the relation z_ij the
methods use is estimated from the clouds (`register.loop_relation`), as a real loop detector would.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hiermap.lcai.config import ConfigurationConfig, LcaiConfig, LcaiError
from hiermap.lcai.configuration import build_configuration, ground_truth_origins, submap_paths, with_loops
from hiermap.lcai.optimize import LcaiResult, optimize
from hiermap.lcai.peers import PeerConfig, kummerle, mapping_only
from hiermap.se2 import wrap_angle
from hiermap.types import Frame, GeoImage, Label, SubmapConfiguration

log = logging.getLogger(__name__)

METHODS = ("odometry", "mapping_only", "kummerle", "appearance_only", "lcai_ga", "lcai")


@dataclass
class MethodResult:
    poses: np.ndarray
    seconds: float
    rms_m: float
    errors_m: np.ndarray
    extra: dict = field(default_factory=dict)


@dataclass
class Evaluation:
    gt: np.ndarray
    config: SubmapConfiguration
    clouds: list[np.ndarray]
    image: GeoImage
    methods: dict[str, MethodResult]
    lcai: LcaiResult | None

    def to_json(self) -> dict:
        m_px = self.image.m_per_px
        out: dict = {
            "n_submaps": int(self.gt.shape[0]),
            "n_loops": int(np.asarray(self.config.loops).reshape(-1, 2).shape[0]),
            "loops": np.asarray(self.config.loops).reshape(-1, 2).tolist(),
            "m_per_px": m_px,
            "image_shape": list(self.image.pixels.shape[:2]),
            "methods": {},
        }
        for k, r in self.methods.items():
            out["methods"][k] = {
                "rms_m": r.rms_m,
                "rms_px": r.rms_m / m_px,
                "seconds": r.seconds,
                "errors_m": np.round(r.errors_m, 4).tolist(),
                **r.extra,
            }
        if self.lcai is not None:
            out["lcai_detail"] = {
                "seconds": self.lcai.seconds,
                "ga_generations": self.lcai.ga_generations,
                "snake_iterations": self.lcai.snake_iterations,
                "snake_energy": np.round(self.lcai.snake_energy, 4).tolist(),
                "ga_best_energy_every_10": np.round(self.lcai.ga_energy[::10], 4).tolist(),
                "energy_parts": self.lcai.energy_parts,
                "config": self.lcai.config.model_dump(),
            }
        return out


def submap_errors(poses: np.ndarray, gt: np.ndarray) -> tuple[float, np.ndarray]:
    """(RMS over s = 1..n-1 (eq 4.56), per-submap distance (n,)) in metres."""
    e = np.hypot(poses[:, 0] - gt[:, 0], poses[:, 1] - gt[:, 1])
    rest = e[1:] if e.shape[0] > 1 else e
    return float(np.sqrt(np.mean(rest**2))), e


def loop_pairs_from_ground_truth(
    frames: Sequence[Frame],
    labels: Sequence[Label],
    radius_m: float = 3.0,
    min_share: float = 0.3,
    min_gap: int = 2,
) -> np.ndarray:
    """(m, 2) submap-id pairs (i, j), i < j: j revisits i per ground truth (see module doc)."""
    ids = np.array([lb.submap_id for lb in labels])
    gt = np.array([f.gt_pose for f in frames], dtype=float)
    pairs = []
    uniq = np.unique(ids)
    for j in uniq:
        fj = gt[ids == j]
        best, best_i = 0.0, None
        for i in uniq[uniq <= j - min_gap]:
            fi = gt[ids == i]
            d = np.hypot(fj[:, None, 0] - fi[None, :, 0], fj[:, None, 1] - fi[None, :, 1])
            dh = np.abs(wrap_angle(fj[:, None, 2] - fi[None, :, 2]))
            share = float(np.mean(np.any((d < radius_m) & (dh < 1.0), axis=1)))
            if share > best:
                best, best_i = share, i
        if best_i is not None and best >= min_share:
            pairs.append((int(best_i), int(j)))
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def evaluate(
    frames: Sequence[Frame],
    labels: Sequence[Label],
    image: GeoImage,
    cfg: LcaiConfig | None = None,
    conf_cfg: ConfigurationConfig | None = None,
    peer_cfg: PeerConfig | None = None,
    loops: np.ndarray | None = None,
    methods: Sequence[str] = METHODS,
) -> Evaluation:
    """Run every method on one run; frames must carry gt_pose. The chain is anchored at the first
    frame's ground-truth pose (the known start, thesis L(0)); nothing else reads ground truth."""
    cfg = cfg or LcaiConfig()
    if peer_cfg is None:  # the Kümmerle peer registers to the same kind of edges as LCAI
        peer_edges = cfg.edge_method if cfg.edge_method in ("auto", "structure") else "canny"
        peer_cfg = PeerConfig(edge_method=peer_edges, structure_gray=cfg.structure_gray)
    if not frames or frames[0].gt_pose is None:
        raise LcaiError("frames: evaluation needs frames with gt_pose (ground truth)")
    bad = [k for k in methods if k not in METHODS]
    if bad:
        raise LcaiError(f"methods: unknown {bad}; choose from {list(METHODS)}")
    conf, clouds = build_configuration(frames, labels, conf_cfg, start_pose=frames[0].gt_pose)
    paths = submap_paths(frames, labels, start_pose=frames[0].gt_pose)
    gt = ground_truth_origins(frames, labels)
    if loops is None:
        loops = loop_pairs_from_ground_truth(frames, labels)
    conf = with_loops(conf, loops)
    out: dict[str, MethodResult] = {}

    def put(name: str, poses: np.ndarray, seconds: float, **extra) -> None:
        rms, e = submap_errors(poses, gt)
        out[name] = MethodResult(poses, seconds, rms, e, extra)
        log.info("%s: rms %.3f m (%.2f s)", name, rms, seconds)

    put("odometry", conf.poses, 0.0)
    t = time.perf_counter()
    lcai = optimize(conf, clouds, image, cfg, paths=paths)
    t_lcai = time.perf_counter() - t
    z = lcai.loop_rel
    conf = with_loops(conf, lcai.loops_used)  # the peers get the same (overlap-checked) loops
    if "mapping_only" in methods:
        t = time.perf_counter()
        put("mapping_only", mapping_only(conf, z, peer_cfg), time.perf_counter() - t)
    if "kummerle" in methods:
        t = time.perf_counter()
        pk, n_priors = kummerle(conf, clouds, image, z, peer_cfg)
        put("kummerle", pk, time.perf_counter() - t, n_priors=n_priors)
    if "appearance_only" in methods:
        t = time.perf_counter()
        app_cfg = cfg.model_copy(update={"epsilon": 0.0, "loop_weight": 0.0})
        app = optimize(conf, clouds, image, app_cfg, paths=paths)
        put("appearance_only", app.final.poses, time.perf_counter() - t)
    if "lcai_ga" in methods and lcai.after_ga is not None:
        put("lcai_ga", lcai.after_ga.poses, lcai.seconds.get("prepare", 0.0) + lcai.seconds.get("ga", 0.0))
    put("lcai", lcai.final.poses, t_lcai)
    return Evaluation(gt, conf, clouds, image, out, lcai)
