"""Core data types shared by every stage of the method (the library's own vocabulary).

These are plain, immutable dataclasses holding numpy arrays. They carry no algorithm and import
nothing but numpy, so `schemas/` (the wire contract) may convert to and from them, and everything
in `hiermap/` speaks them. Frames and conventions:

* World/odometry frame: x east, y north, heading `theta` counter-clockwise from +x, radians.
* Body frame: x forward, y left. A scan's beam `k` has bearing
  `angle_min_rad + k * angle_increment_rad` in the body frame.
* Poses are `(x_m, y_m, theta_rad)` float64 arrays of shape (3,).
* `odom_delta` is the motion since the previous frame, expressed in the previous frame's body frame
  (`dx_m, dy_m, dtheta_rad`): the raw odometry increment. Travelled distance `v_t = hypot(dx, dy)`
  and the dead-reckoned heading `theta_t = sum(dtheta)` follow from it (thesis §3.3.1 uses v_t and
  theta_t). The first frame of a stream has a zero delta.
* `gt_pose` is the reference pose (GPS or SLAM-corrected) when the source has one. The algorithm
  never reads it; only evaluation does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NO_NODE = -1
"""Sentinel node/submap id meaning 'none' (e.g. no matched node)."""


@dataclass(frozen=True)
class Frame:
    """One laser scan plus odometry: the input of the pipeline.

    ranges_m: (d,) float32, metres: finite values >= 0, or +inf for "no return". Importers map
    sensor error codes (NaN, negative) to 0 or +inf; the wire contract rejects NaN and negatives, and
    the segmenter cleans what remains (0 and +inf become max range).
    """

    seq: int
    stamp_s: float
    ranges_m: np.ndarray
    angle_min_rad: float
    angle_increment_rad: float
    max_range_m: float
    odom_delta: np.ndarray  # (3,) float64: dx_m, dy_m, dtheta_rad in the previous body frame
    gt_pose: np.ndarray | None = None  # (3,) float64 world pose, evaluation only

    @property
    def n_beams(self) -> int:
        return int(self.ranges_m.shape[0])


@dataclass(frozen=True)
class Label:
    """Segmentation output for one frame (thesis §3.3.1–3.3.2).

    shift_reason: "start" (first frame), "heading", "appearance", "node" (node length reached
    inside a submap) or "" (no shift). A submap shift always starts a new node too.
    odom_pose: dead-reckoned pose (3,) in the odometry frame, integrated from odom_delta.
    """

    seq: int
    submap_id: int
    node_id: int
    submap_shift: bool
    node_shift: bool
    shift_reason: str
    delta_app: float
    delta_heading_rad: float
    travelled_m: float
    odom_pose: np.ndarray


@dataclass(frozen=True)
class EigenFrame:
    """Projection W_t = U^T (s - Psi) of one frame (eq 3.12-3.13) with the model version used."""

    seq: int
    model_version: int
    w: np.ndarray  # (lambda,) float64


@dataclass(frozen=True)
class EigenModel:
    """The eigenspace after a rebuild (§3.4, rebuilt at submap shifts, §3.6.7).

    mean: (d,) Psi; basis: (d, lambda) U with orthonormal columns;
    submap_ids: (n,) int64 of the completed submaps; submap_means: (n, lambda) W-bar (eq 3.20);
    submap_spreads: (n,) sigma^i of eq 3.21 (mean squared distance); submap_counts: (n,) frames.
    """

    version: int
    seq: int
    mean: np.ndarray
    basis: np.ndarray
    submap_ids: np.ndarray
    submap_means: np.ndarray
    submap_spreads: np.ndarray
    submap_counts: np.ndarray
    vehicle: str = ""
    eigenvalues: np.ndarray | None = None  # (lambda,) variances along U's columns (T^0 background model)
    node_ids: np.ndarray | None = None  # (m,) int64 nodes of the completed submaps
    node_means: np.ndarray | None = None  # (m, lambda) mean eigenframe of each node (node appearance)
    node_counts: np.ndarray | None = None  # (m,) frames per node
    exemplar_nodes: np.ndarray | None = None  # (k,) int64 node of each stored exemplar frame (sorted)
    exemplar_w: np.ndarray | None = None  # (k, lambda) exemplar frames projected in this basis


@dataclass(frozen=True)
class NodeProb:
    node_id: int
    prob: float


@dataclass(frozen=True)
class Belief:
    """Per-frame output of the topological Bayes filter (§3.5).

    node_id: the best *mapped* node when `relocalized` (there are candidates outside the exclusion
    window and the confidence passes the filter's gate), else the node being built now; p_unmapped
    is the posterior of T^0 ("not in the mapped part"). prob: posterior of node_id. topk: best
    mapped alternatives. confidence: the score precision-recall sweeps threshold (defined on every
    frame). hypothesis: "none" | "open" | "confirmed" | "rejected".
    """

    seq: int
    node_id: int
    submap_id: int
    prob: float
    p_unmapped: float
    relocalized: bool
    topk: tuple[NodeProb, ...] = ()
    hypothesis: str = "none"
    hypothesis_node: int = NO_NODE
    confidence: float = 0.0


@dataclass(frozen=True)
class LoopEvent:
    """A loop-closure hypothesis event (§3.6.6): kind is "opened" | "confirmed" | "rejected".

    query_node: the node the vehicle is building at `seq`; matched_node / matched_submap: the old
    place; matched_vehicle: owner of the matched map ("" for the vehicle's own map).
    """

    seq: int
    kind: str
    query_node: int
    matched_node: int
    matched_submap: int
    confidence: float
    matched_vehicle: str = ""


@dataclass(frozen=True)
class Verification:
    """Geometric verification of the filter's claim at one frame (hiermap.verify; not in the thesis).

    node_id: the node the verified claim names (NO_NODE: nothing to verify, e.g. not relocalized);
    matched_seq: the stored frame nearest to the registered pose (the best registration's frame or a
    neighbour on its pass, docs/method-impl.md §5; it names the node; -1 if none);
    T_matched_scan: (3,) pose (x_m, y_m, theta_rad) of the current scan in that stored frame's sensor
    frame; score: inlier_ratio / max(rms_m, floor) × the corridor, free-space, inlier-spread and
    odometric-heading factors (hiermap.verify, docs/method-impl.md §5), 0 when unverified;
    confidence: the score the precision-recall sweep thresholds for the verified method (defined on
    every frame).
    """

    seq: int
    node_id: int = NO_NODE
    submap_id: int = NO_NODE
    matched_seq: int = -1
    T_matched_scan: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inlier_ratio: float = 0.0
    rms_m: float = 0.0  # RMS of the inliers, metres (0 when unverified)
    score: float = 0.0
    confidence: float = 0.0


@dataclass(frozen=True)
class StepOutput:
    """Everything the pipeline says about one frame."""

    label: Label
    eigenframe: EigenFrame
    belief: Belief
    loop_events: tuple[LoopEvent, ...] = ()
    model: EigenModel | None = None  # set on frames where the eigenspace was rebuilt
    verification: Verification | None = None  # set when the pipeline runs the verify stage


@dataclass(frozen=True)
class GeoImage:
    """A georeferenced top-view image (UAV photo or roadmap), the appearance prior I of §4.

    pixels: (H, W) or (H, W, 3) uint8. Pixel (row r, col c) centre maps to world
    `origin_xy_m + R(rotation_rad) @ [c * m_per_px, -r * m_per_px]`: origin is the world position of
    pixel (0, 0)'s centre (top-left), columns run east and rows run south when rotation is 0.
    """

    pixels: np.ndarray
    origin_xy_m: np.ndarray  # (2,)
    m_per_px: float
    rotation_rad: float = 0.0
    source: str = ""


@dataclass(frozen=True)
class SubmapConfiguration:
    """Submap chain for loop closing (§4.2.1): absolute origins, relative odometry transforms,
    their covariances and the loop constraints between submaps.

    poses: (n, 3) L(s) world poses of submap origins; rel: (n-1, 3) x(s) = L(s-1)^-1 ⊕ L(s);
    rel_cov: (n-1, 3, 3); loops: (m, 2) int64 pairs of submap ids declared the same place.
    """

    version: int
    submap_ids: np.ndarray
    poses: np.ndarray
    rel: np.ndarray
    rel_cov: np.ndarray
    loops: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    method: str = "odometry"
    energy: float = float("nan")
    vehicle: str = ""
