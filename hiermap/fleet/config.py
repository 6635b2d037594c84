"""Parameters of the cross-vehicle localizer (topological Bayes filter over a foreign map, §3.5).

Defaults follow `hiermap.bayes.BayesConfig` where the meaning is the same; the T^0 likelihood differs:
there is no "own recent submap" in a foreign map, so T^0 ("not in the other vehicle's map") takes the
whole foreign map's PCA density (eq 3.5 background) plus `unmapped_offset`. The defaults of
`obs_weight`, `unmapped_offset` and `exemplar_var_scale` were chosen on the two-route jungle run
(seed 0, 600 m; docs/fleet.md) and checked on another seed.

`verify` (not in the thesis): geometric verification of the cross claim against the PEER's stored scans
(`hiermap.fleet.verify`, the parameters of a vehicle's own verification, `hiermap.verify`, reused;
`exclusion_m` has no meaning across vehicles and is not used); `verify.enabled=False` is the
appearance-only localizer. With it on, a registration scoring at least `verified_min_score` makes the
cross belief name the verified node, ranked above every unverified claim, and cross loops are
tracked on the verified claims alone (score >= `confirm_min_score`, confirmed after
`verified_confirm_m` of them). The thresholds were chosen on the bundled fleet recording and the
600 m seed-0 world, checked on seed 1 (docs/fleet.md).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from hiermap.verify.config import VerifyConfig


class CrossLocConfig(BaseModel):
    """Cross-vehicle relocalization; defaults run with no file."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    node_appearance: str = Field("exemplars", pattern="^(none|mean|exemplars)$",
                                 description="foreign node likelihood: its submap Gaussian, node mean, "
                                 "or its nearest exemplar frame")
    exemplar_var_scale: float = Field(1.0, gt=0, description="exemplar kernel variance / submap variance")
    obs_weight: float = Field(0.03, ge=0, description="tempering of the log-likelihood per frame")
    evidence_spacing_m: float = Field(1.0, gt=0, description="travel that counts as one full observation")
    var_floor: float = Field(1e-3, gt=0, description="floor on per-dimension variances")
    unmapped_offset: float = Field(-60.0, description="added to the T^0 log-likelihood (before weighting)")
    motion_sigma_m: float = Field(3.0, gt=0, description="σ of the foreign node motion model, metres")
    band_sigmas: float = Field(3.0, gt=0)
    p_enter_per_m: float = Field(0.02, ge=0, le=1, description="T^0 → foreign map, per metre")
    p_leave_per_m: float = Field(0.01, ge=0, le=1, description="foreign map → T^0, per metre")
    top_k: int = Field(5, ge=1)
    relocalize_min_mass: float = Field(0.0, ge=0, le=1,
                                       description="name the best foreign node when its confidence >= this")
    open_threshold: float = Field(0.5, ge=0, le=1)
    hold_threshold: float = Field(0.3, ge=0, le=1)
    confirm_m: float = Field(25.0, ge=0, description="consistent travel that confirms a cross loop")
    reject_m: float = Field(8.0, ge=0)
    consistency_nodes: int = Field(1, ge=0)
    support_scale_m: float = Field(20.0, ge=0, description="confidence × (1-exp(-support/scale)); 0: off")
    verify: VerifyConfig = Field(default_factory=lambda: VerifyConfig(
                                     freespace_power=1.0, candidates="neighbours", frames_per_node=8,
                                     coarse_target_points=0),
                                 description="geometric verification against the peer's scans (the own "
                                 "verifier's parameters with the settings measured across vehicles pinned: "
                                 "free-space power 1, the named node and its chain neighbours × 8 frames, "
                                 "coarse ICP on all points; docs/fleet.md); enabled=False: appearance only")
    verified_min_score: float = Field(3.0, ge=0, description="ICP score from which the cross belief names "
                                      "the verified node with confidence 0.5 + 0.5·score·rms_floor_m (above "
                                      "every unverified claim, whose confidence is halved)")
    confirm_min_score: float = Field(5.0, ge=0, description="ICP score from which a verified claim counts "
                                     "for the cross loop hypotheses (opens one, supports it)")
    verified_confirm_m: float = Field(5.0, ge=0, description="travel on frames whose registration (score >= "
                                      "confirm_min_score) names the hypothesis node that confirms a cross "
                                      "loop (verify on; confirm_m is the appearance-only tracker's)")
