"""One evaluation run: our method and every peer on the same frames, scored by one protocol (§7).

`evaluate(run, ...)` takes our recorded outputs (`RunOutputs`), runs every requested peer on the
same frames, and scores all of them at node and frame level for each radius. The result dict
(`Evaluation.results`, what `hiermap eval --json` writes) is

    {"radius_3.0": {"hiermap": {<node-level scores>, "frame_level": {<frame-level scores>}},
                    "scan_context": {...}, ...},
     "radius_5.0": {...}}

When the run has verifications (`RunOutputs.verifications`, the verify stage ran) "hiermap" is the
verified method and "hiermap_unverified" the filter alone, so the gain is visible. The scores are
`recall_at_100p`, `f1_max`, `pr_auc`, `n_revisits`, `n_claims`, `ms_per_frame` and the localization
error `loc_*` of the named node on revisits (see `protocol`, `scoring`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hiermap.errors import InputError
from hiermap.eval import ours as ours_mod
from hiermap.eval.groundtruth import GroundTruth, build_ground_truth, gt_poses
from hiermap.eval.protocol import Matches, MethodScores, frames_to_nodes, score_method
from hiermap.peers import PEER_NAMES
from hiermap.peers.base import PeerResult
from hiermap.types import Belief, EigenModel, Frame, Label, LoopEvent, Verification

log = logging.getLogger(__name__)
OURS = "hiermap"
OURS_UNVERIFIED = "hiermap_unverified"


@dataclass(frozen=True)
class RunOutputs:
    """What a run of our pipeline recorded for one vehicle (all lists in seq order)."""

    frames: Sequence[Frame]
    labels: Sequence[Label]
    beliefs: Sequence[Belief]
    models: Sequence[EigenModel] = ()
    loop_events: Sequence[LoopEvent] = ()
    ms_per_frame: float = float("nan")
    pipeline_cfg: object | None = None  # hiermap.pipeline.PipelineConfig
    verifications: Sequence[Verification] = ()  # empty: the verify stage did not run
    verify_ms_per_frame: float = float("nan")  # part of ms_per_frame spent verifying (NaN: unknown)


@dataclass
class Evaluation:
    results: dict[str, dict[str, dict]]
    gt: dict[float, GroundTruth]
    scores: dict[float, dict[str, dict[str, MethodScores]]]  # radius -> level -> method -> scores
    matches: dict[str, dict[str, Matches]]  # level -> method -> matches
    nodes: np.ndarray
    peer_ms: dict[str, float] = field(default_factory=dict)


def make_peer(name: str):  # noqa: ANN201 - returns one of the peer classes
    """A peer object with its default config, by name (one of `hiermap.peers.PEER_NAMES`)."""
    if name == "scan_context":
        from hiermap.peers.scan_context import ScanContextPeer

        return ScanContextPeer()
    if name == "histogram":
        from hiermap.peers.histogram import RangeHistogramPeer

        return RangeHistogramPeer()
    if name == "hist_icp":
        from hiermap.peers.hist_icp import HistIcpPeer

        return HistIcpPeer()
    if name == "eigen_nn":
        from hiermap.peers.eigen_nn import EigenNNPeer

        return EigenNNPeer()
    if name == "seqslam":
        from hiermap.peers.seqslam import SeqSlamPeer

        return SeqSlamPeer()
    raise InputError(f"unknown peer {name!r}; choose from {', '.join(PEER_NAMES)}")


def run_peer(
    name: str, frames: Sequence[Frame], eigenframes: np.ndarray | None, exclusion_m: float
) -> PeerResult:
    """Run one peer with its default config and the given exclusion window."""
    peer = make_peer(name)
    peer.cfg = peer.cfg.model_copy(update={"exclusion_m": exclusion_m})
    if name in ("eigen_nn", "seqslam"):
        return peer.run(frames, eigenframes)
    return peer.run(frames)


def evaluate(
    run: RunOutputs,
    radii: Sequence[float] = (3.0, 5.0),
    peers: Sequence[str] = PEER_NAMES,
    exclusion_m: float = 10.0,
    heading_tol_rad: float = 1.0,
    score: str = "confidence",
    on_progress: Callable[[str], None] | None = None,
) -> Evaluation:
    """Score ours and every peer in `peers` for each radius (m), at node and frame level."""
    frames = list(run.frames)
    if not frames:
        raise InputError("the recording has no frames to evaluate")
    for p in peers:
        if p not in PEER_NAMES:
            raise InputError(f"unknown peer {p!r}; choose from {', '.join(PEER_NAMES)}")
    poses = gt_poses(frames)
    nodes = ours_mod.node_of_frame(run.labels, frames)
    node_m = ours_mod.node_matches(run.beliefs, frames, score)
    W = ours_mod.reproject(frames, run.models[-1], run.pipeline_cfg) if run.models else None
    frame_m = ours_mod.frame_matches(node_m, nodes, W) if W is not None else Matches(
        np.full(len(frames), -1, np.int64), np.full(len(frames), -np.inf), "frame"
    )
    matches: dict[str, dict[str, Matches]] = {"node": {OURS: node_m}, "frame": {OURS: frame_m}}
    ms = {OURS: float(run.ms_per_frame)}
    if run.verifications:
        ver_m = ours_mod.verified_node_matches(run.verifications, frames)
        matches["node"] = {OURS: ver_m, OURS_UNVERIFIED: node_m}
        matches["frame"] = {OURS: ours_mod.verified_frame_matches(ver_m, run.verifications, frames),
                            OURS_UNVERIFIED: frame_m}
        ms[OURS_UNVERIFIED] = float(run.ms_per_frame) - float(run.verify_ms_per_frame)
    for p in peers:
        if on_progress:
            on_progress(p)
        res = run_peer(p, frames, W, exclusion_m)
        fm = Matches(res.best_frame, res.score, "frame")
        matches["frame"][p] = fm
        matches["node"][p] = frames_to_nodes(fm, nodes)
        ms[p] = res.ms_per_frame
        log.info("peer %s: %.2f ms/frame", p, res.ms_per_frame)
    results: dict[str, dict[str, dict]] = {}
    gts: dict[float, GroundTruth] = {}
    all_scores: dict[float, dict[str, dict[str, MethodScores]]] = {}
    for r in radii:
        gt = build_ground_truth(poses, float(r), heading_tol_rad, exclusion_m)
        gts[float(r)] = gt
        per_level: dict[str, dict[str, MethodScores]] = {"node": {}, "frame": {}}
        block: dict[str, dict] = {}
        for name in matches["node"]:
            sn = score_method(gt, matches["node"][name], nodes, ms[name])
            sf = score_method(gt, matches["frame"][name], nodes, ms[name])
            per_level["node"][name], per_level["frame"][name] = sn, sf
            block[name] = {**sn.summary(), "frame_level": sf.summary()}
        results[f"radius_{float(r):.1f}"] = block
        all_scores[float(r)] = per_level
    return Evaluation(results, gts, all_scores, matches, nodes, ms)
