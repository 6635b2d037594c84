"""Our method's answers under the protocol, from its recorded outputs (method.md §7 "Granularity").

* **Node level** — at frame t the filter names `Belief.node_id` when `Belief.relocalized` (the MAP
  state is a mapped node, not T^0); otherwise it claims nothing. The confidence swept for the PR
  curve is `Belief.confidence` (the filter's published event confidence; `score="prob"` uses the
  MAP posterior instead). With geometric verification (`hiermap.verify`) the method's claim is
  `Verification.node_id` (NO_NODE: no claim) and its confidence `Verification.confidence`
  (`verified_node_matches`); the filter alone is still scored, as `hiermap_unverified`.
* **Frame level** — verified: the stored frame the scan registered to (`Verification.matched_seq`).
  Unverified: ours names the frame of the matched node nearest to frame t in eigenspace.
  Recorded eigenframes come from different model versions (the basis is rebuilt at every submap
  shift), so they are not comparable across versions; every frame is therefore **re-projected with
  the final eigen model** of the run: `W = Uᵀ(s − Ψ)` with `s` from the pipeline's own
  preprocessing (`Eigenspace.preprocess`, run over the frames in order so stateful alignment sees
  the same sequence). Only frames of the node recorded before t are considered.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hiermap.errors import InputError
from hiermap.eval.protocol import Matches
from hiermap.types import Belief, EigenModel, Frame, Label, Verification

SCORES = ("confidence", "prob")


def node_of_frame(labels: Sequence[Label], frames: Sequence[Frame]) -> np.ndarray:
    """(n,) node id of each frame (by seq), from our segmentation labels."""
    by_seq = {lab.seq: lab.node_id for lab in labels}
    missing = [f.seq for f in frames if f.seq not in by_seq]
    if missing:
        raise InputError(
            f"{len(missing)} frames have no label (first seq={missing[0]}); the recording must hold the "
            "labels of every frame (run `hiermap run REC.mcap -o OUT.mcap` and evaluate OUT.mcap)"
        )
    return np.array([by_seq[f.seq] for f in frames], dtype=np.int64)


def node_matches(beliefs: Sequence[Belief], frames: Sequence[Frame], score: str = "confidence") -> Matches:
    """Node-level answer of the filter: MAP node when relocalized, with its confidence."""
    if score not in SCORES:
        raise InputError(f"score must be one of {SCORES}, got {score!r}")
    by_seq = {b.seq: b for b in beliefs}
    n = len(frames)
    target = np.full(n, -1, dtype=np.int64)
    conf = np.full(n, -np.inf)
    for i, f in enumerate(frames):
        b = by_seq.get(f.seq)
        if b is None or not b.relocalized or b.node_id < 0:
            continue
        target[i] = b.node_id
        conf[i] = b.confidence if score == "confidence" else b.prob
    return Matches(target, conf, "node")


def verified_node_matches(verifications: Sequence[Verification], frames: Sequence[Frame]) -> Matches:
    """Node-level answer of the verified method: `Verification.node_id` with its confidence."""
    by_seq = {v.seq: v for v in verifications}
    n = len(frames)
    target = np.full(n, -1, dtype=np.int64)
    conf = np.full(n, -np.inf)
    for i, f in enumerate(frames):
        v = by_seq.get(f.seq)
        if v is None or v.node_id < 0:
            continue
        target[i] = v.node_id
        conf[i] = v.confidence
    return Matches(target, conf, "node")


def verified_frame_matches(node_m: Matches, verifications: Sequence[Verification],
                           frames: Sequence[Frame]) -> Matches:
    """Frame-level answer of the verified method: the frame index of `Verification.matched_seq`
    (−1 when the claim has no registered frame or that frame is not in `frames`)."""
    index = {f.seq: i for i, f in enumerate(frames)}
    by_seq = {v.seq: v for v in verifications}
    target = np.full(len(frames), -1, dtype=np.int64)
    for i, f in enumerate(frames):
        v = by_seq.get(f.seq)
        if v is not None and v.node_id >= 0 and v.matched_seq >= 0 and node_m.target[i] >= 0:
            target[i] = index.get(v.matched_seq, -1)
    score = np.where(target >= 0, node_m.score, -np.inf)
    return Matches(target, score, "frame")


def reproject(frames: Sequence[Frame], model: EigenModel, pipeline_cfg: object | None = None) -> np.ndarray:
    """(n, λ) eigenframes of all frames in the final model, with the pipeline's preprocessing.

    pipeline_cfg: a `hiermap.pipeline.PipelineConfig` (None: defaults).
    """
    from hiermap.eigenspace import Eigenspace
    from hiermap.pipeline import PipelineConfig

    cfg = pipeline_cfg if pipeline_cfg is not None else PipelineConfig()
    space = Eigenspace(cfg.eigenspace, cfg.alignment)  # type: ignore[attr-defined]
    S = np.stack([space.preprocess(f) for f in frames])
    if S.shape[1] != model.mean.shape[0]:
        raise InputError(
            f"final eigen model has dimension {model.mean.shape[0]} but the preprocessed frames have "
            f"{S.shape[1]}; evaluate with the config the run used (it is in the recording's metadata)"
        )
    return (S - model.mean) @ model.basis


def frame_matches(node_m: Matches, nodes: np.ndarray, W: np.ndarray) -> Matches:
    """Frame-level answer: for each node claim, the node's earlier frame nearest in eigenspace."""
    n = len(nodes)
    target = np.full(n, -1, dtype=np.int64)
    for t in np.flatnonzero(node_m.target >= 0):
        members = np.flatnonzero((nodes == node_m.target[t]) & (np.arange(n) < t))
        if len(members) == 0:
            continue
        d = np.linalg.norm(W[members] - W[t], axis=1)
        target[t] = members[int(np.argmin(d))]
    score = np.where(target >= 0, node_m.score, -np.inf)
    return Matches(target, score, "frame")
