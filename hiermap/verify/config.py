"""Configuration of the geometric verification stage (`hiermap.verify`; not in the thesis).

The stage checks the Bayes filter's claim (§3.5 names a mapped node) by registering the current
scan to stored scans of the named node with 2D point-to-point ICP (`hiermap.peers.icp`), the way
practical 2D loop closing verifies a place-recognition candidate, and (global search) to the stored
scans nearest in appearance anywhere, so a wrong claim can be corrected. Every field has a default that
runs with no file; the defaults were chosen by measurement on all bundled logs (docs/evaluation.md).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class VerifyConfig(BaseModel):
    """Parameters of `hiermap.verify.Verifier` (all lengths in metres, angles in radians)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = Field(True, description="False: the pipeline skips verification (thesis-pure method)")
    candidates: str = Field("topk", pattern="^(map|neighbours|topk)$",
                            description="map: verify the filter's MAP node; neighbours: the MAP node and "
                            "its two neighbours in the node chain; topk (default): re-rank its top-k nodes "
                            "(3 × 4 frames with coarse_target_points=90: best five-log totals at ~1.05–1.1× "
                            "the cost of neighbours × 8, docs/method-impl.md §5)")
    top_k: int = Field(3, ge=1, description="nodes of the belief's top-k re-ranked when candidates=topk")
    frames_per_node: int = Field(4, ge=1, description="stored frames tried, nearest in appearance: per node "
                                 "(map, topk) or in all (neighbours); 4 with topk 3 (neighbours measured "
                                 "best with 8; docs/method-impl.md §5)")
    exclusion_m: float = Field(10.0, ge=0, description="stored frames less than this travel back are skipped")
    descriptor_size: int = Field(32, ge=4, description="quantiles of the sorted ranges used to pick frames")
    descriptor_clip_m: float = Field(20.0, gt=0, description="ranges clipped here in the descriptor")
    max_point_range_m: float = Field(40.0, gt=0, description="beams farther than this are not used as points")
    max_stored_points: int = Field(180, ge=3, description="points kept per stored scan (even beam stride)")
    max_source_points: int = Field(60, ge=3, description="points of the current scan ICP aligns")
    icp: str = Field("plane", pattern="^(plane|point)$",
                     description="ICP error: point-to-plane (target normals) or point-to-point")
    init_rotations_rad: tuple[float, ...] = Field((0.0, -0.5, 0.5), min_length=1,
                                                  description="initial rotations of the coarse ICP runs")
    coarse_iter: int = Field(4, ge=1, description="ICP iterations from each initial rotation")
    refine_iter: int = Field(12, ge=0, description="ICP iterations refining the best start")
    max_corr_m: float = Field(1.0, gt=0, description="ICP correspondence gate")
    inlier_m: float = Field(0.2, gt=0, description="inlier distance after convergence")
    rms_floor_m: float = Field(0.02, gt=0, description="floor of the inlier RMS in the score")
    constraint_power: float = Field(0.5, ge=0, description="score × (λmin/λmax of the inliers' normal "
                                    "scatter)^power: down-weights slides along corridors; 0: off")
    confidence: str = Field("score_x_prob", pattern="^(score|score_x_prob|score_x_conf)$",
                            description="verified confidence: ICP score, or times the filter's posterior "
                            "of the named node (prob) or its confidence")
    global_frames: int = Field(5, ge=0, description="also register, on every frame, the G stored frames "
                               "nearest in appearance across the whole store (outside the exclusion window), "
                               "alongside the filter's candidates; the best registration names the node; "
                               "0: off")
    global_prior: float = Field(0.7, ge=0, le=1, description="posterior floor given to a candidate found "
                                "by the global search (see global_confidence)")
    global_confidence: str = Field("max", pattern="^(max|fixed)$",
                                   description="max: score × max(filter posterior of the named node, "
                                   "global_prior); fixed: score × posterior for the filter's candidates, "
                                   "× global_prior for appearance-only ones")
    refine_top: int = Field(1, ge=1, description="distinct candidate frames refined after the coarse pass "
                            "(best by inlier ratio, RMS); with more than one, the highest verified "
                            "confidence names the node")
    freespace_power: float = Field(8.0, ge=0, description="score × (1 − free-space violation ratio)^power: "
                                   "points of one scan that the registration puts where the other scan's "
                                   "beams saw through (hiermap.verify.freespace); 0: off; 8 measured best "
                                   "(docs/method-impl.md §5)")
    freespace_bins: int = Field(180, ge=8, description="bearing bins over the full circle of the stored "
                                "polar profile (float16 each)")
    freespace_margin_m: float = Field(0.5, ge=0, description="a point violates free space when its range is "
                                      "below the other scan's beam range by more than this")
    freespace_no_return_m: float = Field(0.0, ge=0, description="a beam without a return (inf or max range) "
                                         "counts as free space this far (capped at the sensor's max range); "
                                         "0: no evidence")
    spread_ref_m: float = Field(3.0, gt=0, description="inlier spread (RMS distance of the matched points "
                                "from their centroid) at and above which a registration is fully trusted")
    spread_power: float = Field(1.5, ge=0, description="score × min(1, spread / spread_ref_m)^power: "
                                "down-weights registrations of a small structure (a corner seen from "
                                "1 m); 0: off")
    heading_check: bool = Field(True, description="score × odometric heading consistency: the "
                                "registration's rotation against the two frames' dead-reckoned headings "
                                "(a corridor seen the opposite way registers with a small rotation)")
    heading_tol_rad: float = Field(0.75, ge=0, description="heading disagreement accepted at zero travel "
                                   "between the two frames")
    heading_drift_rad_per_m: float = Field(0.02, ge=0, description="accepted disagreement grows this much "
                                           "per metre of odometric travel between the two frames (drift)")
    heading_decay_rad: float = Field(0.3, gt=0, description="beyond the accepted disagreement d, the factor "
                                     "is exp(−(excess / this)²)")
    coarse_source_points: int = Field(0, ge=0, description="points of the current scan the coarse ICP pass "
                                      "aligns (even stride of the source points; the refinement uses all "
                                      "max_source_points); 0: all")
    init_heading: str = Field("zero", pattern="^(zero|odom|odom_zero)$",
                              description="centre of the coarse ICP's initial rotations per stored frame: "
                              "zero: init_rotations_rad as they are; odom: init_rotations_rad as offsets "
                              "from the odometric heading change between the stored frame and the current "
                              "one (the rotation heading_check expects); odom_zero: those starts plus one "
                              "from zero rotation")
    heading_prune_rad: float = Field(0.0, ge=0, description="with heading_check: a coarse ICP start is "
                                     "skipped when its rotation disagrees with the odometric heading change "
                                     "by more than the accepted disagreement (heading_tol_rad + drift × "
                                     "travel) plus this (a coarse run turns a few tenths of a radian, so it "
                                     "would end rejected anyway); 0: off")
    coarse_target_points: int = Field(90, ge=0, description="points of each stored scan the coarse ICP "
                                      "iterations align to (even stride; the coarse pass's inlier ratio and "
                                      "RMS that rank the runs, and the refinement, use all of them); 0: all")
    coarse_prune_iter: int = Field(0, ge=0, description="after this many coarse ICP iterations, the runs "
                                   "whose inlier ratio is below coarse_prune_keep × the best run's stop "
                                   "(cheaper coarse pass); 0: off")
    coarse_prune_keep: float = Field(0.7, ge=0, le=1, description="fraction of the best run's inlier ratio "
                                     "a coarse run needs to go on past coarse_prune_iter")
    nearest_chain_m: float = Field(6.0, ge=0, description="name the stored frame nearest to the verified "
                                   "pose: the registration's pose composed with the dead-reckoned poses of "
                                   "the stored frames within this travel of the matched one (same pass; "
                                   "hiermap.verify.nearest), instead of the matched frame; 0: off")
    nearest_radius_m: float = Field(3.0, gt=0, description="distance scale of the nearest-frame metric "
                                    "max(d / nearest_radius_m, |dθ| / nearest_heading_rad)")
    nearest_heading_rad: float = Field(0.9, gt=0, description="heading scale of the nearest-frame metric")
    propagate_frames: int = Field(2, ge=0, description="match propagation: when the previous frame was "
                                  "verified with confidence >= propagate_min_conf, also register this "
                                  "many stored frames nearest to the pose predicted by that registration and "
                                  "the odometry between the two frames (revisits are runs); 0: off")
    propagate_min_conf: float = Field(0.5, ge=0, description="verified confidence (before the box factor) "
                                      "a match needs to be propagated (0.2 gains CSAIL, loses one Intel "
                                      "frame, ~1.1× the verify cost: docs/method-impl.md §5)")
    propagate_gap: int = Field(3, ge=1, description="a confident match keeps being propagated for this many "
                               "frames after it while no newer one replaces it (1: from the previous frame "
                               "only)")
    propagate_prior: float = Field(0.7, ge=0, le=1, description="posterior floor of a propagated candidate "
                                   "(as global_prior for the global ones)")
    propagate_refine: bool = Field(True, description="also refine the best propagated candidate when the "
                                   "coarse pass ranks none of them among the refine_top (the highest "
                                   "verified confidence then names the node)")
    propagate_chain_m: float = Field(6.0, gt=0, description="travel around the previous match searched for "
                                     "the frames nearest to the predicted pose")
    propagate_init: bool = Field(True, description="start the propagated candidates' ICP from the predicted "
                                 "pose (translation and rotation ± init_rotations_rad) instead of zero")
    nearest_box_decay: float = Field(0.05, ge=0, description="confidence × exp(−(max(0, ratio − 1) / "
                                     "this)²), ratio = the nearest-frame metric of the named frame: a "
                                     "registration that puts the current sensor farther than "
                                     "nearest_radius_m or nearest_heading_rad from every stored frame of "
                                     "that stretch says it is not at a stored place; 0: off")
    # -- heading-drift tracking between passes (hiermap.verify.drift, passes; step 8) -----------------------
    drift_tracking: bool = Field(True, description="heading-drift tracking between passes "
                                 "(hiermap.verify.drift; our addition): fit the odometric heading drift "
                                 "along the travel from the confident matches so far and check a "
                                 "registration's rotation against the drift-corrected odometric heading "
                                 "change where that is tighter than heading_tol_rad + "
                                 "heading_drift_rad_per_m × travel; False: the raw check only (as before)")
    drift_hypotheses: int = Field(5, ge=1, description="2π-branch hypotheses of the drift model kept after "
                                  "the first ambiguous loop (hiermap.verify.drift_branches); 1: one "
                                  "model, ambiguous matches refused")
    drift_knot_m: float = Field(10.0, gt=0, description="travel between the knots of the drift model")
    drift_rate_prior_rad_per_m: float = Field(0.05, gt=0, description="prior std of the drift rate (Intel's "
                                              "odometry drifts by ~0.057 rad/m, the other logs by < 0.01)")
    drift_walk_rad_per_sqrt_m: float = Field(0.04, gt=0, description="random walk of the drift itself "
                                             "(std per sqrt(m) of travel)")
    drift_rate_walk: float = Field(0.0001, gt=0, description="random walk of the drift rate (rad/m per "
                                   "sqrt(m) of travel)")
    drift_meas_std_rad: float = Field(0.1, gt=0, description="std of one match's drift measurement "
                                      "(registration heading error)")
    drift_min_conf: float = Field(2.0, ge=0, description="verified confidence a match needs to be offered to "
                                  "the drift model")
    drift_gate_rad: float = Field(0.8, gt=0, description="a measurement farther than min(this, 3 predicted "
                                  "stds) from the prediction is refused (an alias seen at 90° or 180°)")
    drift_max_std_rad: float = Field(1.0, gt=0, description="a measurement is refused while the prediction's "
                                     "std is above this (its 2π branch and the gate are not reliable)")
    drift_monitor: bool = Field(True, description="with drift_tracking: test the drift hypothesis "
                                "online (hiermap.verify.drift_monitor; ours): a CUSUM over the refusals of "
                                "informative confident matches raises an alarm at ln(1/drift_monitor_alpha), "
                                "and the branch choice is re-fitted from the recent offers, the evidence "
                                "first (kept when it explains more of them, heading and drift-corrected "
                                "position); False: the drift model as before")
    drift_monitor_p0: float = Field(0.25, gt=0, lt=1, description="refusal probability of an informative "
                                    "confident match under a correct drift model (the alias rate)")
    drift_monitor_p1: float = Field(0.75, gt=0, lt=1, description="refusal probability under a wrong drift "
                                    "model (> drift_monitor_p0)")
    drift_monitor_alpha: float = Field(0.01, gt=0, lt=1, description="false-alarm probability of one "
                                       "excursion of the CUSUM under a correct model (threshold ln(1/this))")
    drift_monitor_margin: int = Field(1, ge=1, description="the re-fitted drift model replaces the "
                                      "current one only when it explains at least this many more of the "
                                      "recent offers")
    drift_monitor_history: int = Field(400, ge=1, description="recent drift-model offers kept for the "
                                       "re-fit on an alarm")
    drift_tol_rad: float = Field(0.3, ge=0, description="drift-corrected heading disagreement accepted at "
                                 "zero prediction std")
    drift_sigmas: float = Field(2.0, ge=0, description="the accepted drift-corrected disagreement grows by "
                                "this × the prediction's std")
    drift_position_check: bool = Field(True, description="with drift_tracking: score × agreement of the "
                                       "registration's translation with the drift-corrected dead reckoning "
                                       "between the two frames (hiermap.verify.passes): an alias 20 m away "
                                       "registers with a small offset, the corrected odometry says 20 m")
    drift_pos_tol_m: float = Field(2.0, ge=0, description="position disagreement accepted at zero travel "
                                   "between the two frames")
    drift_pos_per_m: float = Field(0.02, ge=0, description="accepted position disagreement grows by this "
                                   "per metre of travel between the two frames (odometric scale error)")
    drift_pos_lever: float = Field(0.1, ge=0, description="... and by this × the predicted drift std (rad) × "
                                   "that travel (heading uncertainty times lever arm; 0.1 measured best, 0 "
                                   "sinks CSAIL: docs/method-impl.md §5)")
    drift_pos_decay_m: float = Field(1.0, gt=0, description="beyond the accepted disagreement, the factor is "
                                     "exp(−(excess / this)²)")
    drift_box_reg_std_rad: float = Field(0.0, ge=0, description="> 0: the box factor and nearest-frame "
                                         "naming use the inverse-variance mean of the registration's "
                                         "rotation (this std) and the drift-corrected odometric heading "
                                         "change (the drift model's std) where that model is informative; "
                                         "0: the registration's rotation (default)")
    nearest_drift_corrected: bool = Field(True, description="with drift_tracking: the nearest-frame "
                                          "naming and the box factor compose the registration with the "
                                          "drift-corrected dead-reckoned poses of the matched frame's "
                                          "stretch (hiermap.verify.passes) instead of the raw ones (Intel's "
                                          "odometric heading drifts up to 0.09 rad/m, 0.2 rad over 2 m; "
                                          "Intel R@100%P 0.448 -> 0.506, five-log F1max / PR-AUC totals "
                                          "-0.001: docs/method-impl.md §5 step 8)")
    # -- multi-scan context check (hiermap.verify.context; step 9, opt-in) ---------------------------------
    context_check: bool = Field(False, description="multi-scan context check (hiermap.verify.context; "
                                "ours, not in the thesis): the registered claim's confidence × (1 − v)^"
                                "context_power · q^context_ratio_power, v / q the free-space violation and "
                                "inlier ratio of the current context (the last context_m of travel) "
                                "registered to the stored context around the matched frame. Off by default: "
                                "on top of drift tracking it lowers ACES's and Infinite Corridor's "
                                "recall@100%P (docs/method-impl.md §5 step 9)")
    context_m: float = Field(5.0, gt=0, description="travel of each context: the current scan's last "
                             "context_m, the matched frame's ± context_m on its own pass")
    context_step_m: float = Field(1.0, gt=0, description="context frames: one per this much travel")
    context_frame_points: int = Field(45, ge=3, description="points of each current-context frame "
                                      "(even stride)")
    context_source_points: int = Field(100, ge=10, description="points of the whole current context "
                                       "registered (even stride)")
    context_target_points: int = Field(500, ge=10, description="points of the stored context registered "
                                       "to (even stride)")
    context_iter: int = Field(0, ge=0, description="point-to-plane ICP iterations of the context "
                              "registration, started at the claim's pose")
    context_inlier_m: float = Field(0.25, gt=0, description="inlier distance of the context registration")
    context_power: float = Field(8.0, ge=0, description="confidence × (1 − context free-space violation "
                                 "ratio)^this")
    context_vote_frac: float = Field(0.34, ge=0, le=1, description="a context point violates free space "
                                     "when at least this fraction of the stored-context frames that see its "
                                     "bearing (and at least one) saw through it; 0: any one frame")
    context_self_norm: bool = Field(True, description="subtract the stored context's own violation "
                                    "ratio (its frames against each other: chain error, moving things) "
                                    "from the current context's")
    context_ratio_power: float = Field(0.0, ge=0, description="confidence × (context inlier ratio)^this")
    context_min_conf: float = Field(0.0, ge=0, description="only registrations with a verified "
                                    "confidence at least this get the context check (cost)")
    context_chain_iter: int = Field(10, ge=0, description="ICP iterations registering each frame to the "
                                    "previous one (the local chain the contexts are placed by); 0: "
                                    "dead reckoning alone")
    context_chain_starts_rad: tuple[float, ...] = Field(
        (0.0, -0.3, 0.3), min_length=1, description="rotations (offsets from the odometric step) the chain "
        "ICP starts from; the run with most inliers wins")
    context_chain_points: int = Field(90, ge=10, description="points of the current scan the chain ICP "
                                      "aligns (even stride)")

    @model_validator(mode="after")
    def _monitor_rates(self) -> VerifyConfig:
        if self.drift_monitor_p0 >= self.drift_monitor_p1:
            raise ValueError(f"drift_monitor_p0={self.drift_monitor_p0} must be below drift_monitor_p1="
                             f"{self.drift_monitor_p1} (refusal rate under a correct vs a wrong drift model)")
        return self
