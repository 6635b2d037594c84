"""Candidate generation of the verify stage (`hiermap.verify`; not in the thesis).

Which stored frames the current scan is registered to (docs/method-impl.md §5, step 2):

* **the filter's claim** (`claim_candidates`), when `belief.relocalized`: per node the
  `frames_per_node` stored frames nearest in appearance (`ScanStore.nearest_of_node`, sorted-range
  quantiles) of each of the belief's top-k nodes (`candidates="topk"`), of the MAP node (`"map"`), or,
  in all, among the MAP node and its two chain neighbours (`"neighbours"`: the filter is often one
  node off); each with the filter's posterior of its node as prior;
* **the global search** (`global_candidates`), on every frame: the `global_frames` stored frames
  nearest in appearance across the whole store (`ScanStore.nearest_global`), not already taken, with
  the filter's posterior of their node floored at `global_prior` ("max") or `global_prior` ("fixed");
* **the coarse starts** (`coarse_starts`): the initial rotations of each candidate's coarse ICP
  (`register.initial_rotations`: fixed or offsets from the odometric heading change), the starts
  the odometric heading check would reject by more than `heading_prune_rad` set to NaN (not run).

Only frames whose travel lies more than `exclusion_m` behind the current frame (`max_travel_m`) are
candidates. Propagated candidates (a confident match's predicted pose) are `hiermap.verify.propagate`.
"""

from __future__ import annotations

import numpy as np

from hiermap.se2 import wrap_angle
from hiermap.types import Belief
from hiermap.verify.config import VerifyConfig
from hiermap.verify.register import initial_rotations
from hiermap.verify.store import ScanStore

Candidates = tuple[list[int], list[tuple[int, float]]]  # stored indices, (node id, prior) of each


def posteriors(belief: Belief) -> dict[int, float]:
    """The filter's posterior per node it lists (top-k, and the MAP node when relocalized)."""
    post = {int(t.node_id): float(t.prob) for t in belief.topk}
    if belief.relocalized and belief.node_id >= 0:
        post[int(belief.node_id)] = float(belief.prob)
    return post


def claim_nodes(belief: Belief, cfg: VerifyConfig) -> list[tuple[int, float]]:
    """(node id, filter posterior) of the nodes to verify, the MAP node first (then top-k with "topk")."""
    out = [(int(belief.node_id), float(belief.prob))]
    if cfg.candidates == "topk":
        for np_ in belief.topk[: cfg.top_k]:
            if np_.node_id != belief.node_id and np_.node_id >= 0:
                out.append((int(np_.node_id), float(np_.prob)))
    return out


def claim_candidates(store: ScanStore, cfg: VerifyConfig, belief: Belief, max_travel_m: float,
                     desc: np.ndarray) -> Candidates:
    """Stored indices of the filter's claim (desc: (descriptor_size,) of the current frame; frames with
    travel <= max_travel_m, metres) and (node, filter posterior) of each."""
    idx: list[int] = []
    owner: list[tuple[int, float]] = []
    if cfg.candidates == "neighbours":  # the MAP node and the nodes before and after it
        nb = [belief.node_id, belief.node_id - 1, belief.node_id + 1]
        for i in store.nearest_of_node(nb, desc, max_travel_m, cfg.frames_per_node):
            idx.append(i)
            owner.append((store.node_of(i), float(belief.prob)))
    else:
        for node, prob in claim_nodes(belief, cfg):
            for i in store.nearest_of_node(node, desc, max_travel_m, cfg.frames_per_node):
                idx.append(i)
                owner.append((node, prob))
    return idx, owner


def global_candidates(store: ScanStore, cfg: VerifyConfig, belief: Belief, max_travel_m: float,
                      desc: np.ndarray, taken: list[int]) -> Candidates:
    """The `global_frames` stored frames nearest in appearance anywhere (not already in `taken`),
    with (node, prior): the filter's posterior of that node (MAP or top-k; 0 if absent) floored at
    `global_prior` ("max"), or `global_prior` ("fixed")."""
    post = posteriors(belief)
    seen = set(taken)
    idx: list[int] = []
    owner: list[tuple[int, float]] = []
    for i in store.nearest_global(desc, max_travel_m, cfg.global_frames):
        if i in seen:
            continue
        node = store.node_of(i)
        prior = cfg.global_prior if cfg.global_confidence == "fixed" else max(post.get(node, 0.0),
                                                                              cfg.global_prior)
        idx.append(i)
        owner.append((node, prior))
    return idx, owner


def coarse_starts(store: ScanStore, cfg: VerifyConfig, idx: list[int], travel_m: float,
                  heading_rad: float) -> np.ndarray | None:
    """(len(idx), n_starts) initial rotations (rad) of the coarse ICP runs, NaN where the heading
    check prunes a start; None: the fixed `init_rotations_rad` for every candidate. travel_m /
    heading_rad: the current frame's odometric travel and dead-reckoned heading."""
    if not ((cfg.init_heading != "zero" or (cfg.heading_check and cfg.heading_prune_rad > 0)) and idx):
        return None
    rel = np.array([heading_rad - store.odom_heading_of(i) for i in idx])
    starts = initial_rotations(rel, cfg)
    if cfg.heading_check and cfg.heading_prune_rad > 0:
        e = np.abs(wrap_angle(rel[:, None] - starts))
        gone = np.maximum(0.0, travel_m - np.array([store.travelled_m[i] for i in idx]))
        d = cfg.heading_tol_rad + cfg.heading_drift_rad_per_m * gone
        starts = np.where(e - d[:, None] > cfg.heading_prune_rad, np.nan, starts)
    return starts
