"""Configuration and error type of LCAI (thesis Chapter 4): one pydantic model with defaults.

Every parameter of §4.3–4.5 is here; the defaults run with no file. Units are in the names.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from hiermap.errors import InputError


class LcaiError(InputError):
    """Bad input to LCAI (image, configuration, clouds, loops): the message names field and value."""


class ConfigurationConfig(BaseModel):
    """Submap configuration from odometry (§4.2.1) and the synthetic motion model P_s (§4.5.3)."""

    model_config = ConfigDict(extra="forbid")
    sigma_x_per_m: float = Field(0.02, gt=0, description="ς_x: variance of Δx per metre of |Δx| (m²/m)")
    sigma_y_per_m: float = Field(0.02, gt=0, description="ς_y: variance of Δy per metre of |Δy| (m²/m)")
    sigma_theta_per_rad: float = Field(0.02, gt=0, description="ς_γ: variance of Δγ per rad of |Δγ|")
    var_floor_xy_m2: float = Field(0.05, gt=0, description="floor of the translational variances (m²)")
    var_floor_theta_rad2: float = Field(3e-4, gt=0, description="floor of the heading variance (rad²)")
    max_points_per_submap: int = Field(400, ge=8, description="subsample each submap cloud to this")
    min_range_m: float = Field(0.1, ge=0)
    max_point_range_m: float = Field(
        8.0,
        gt=0,
        description="keep beams up to this range: the structure next to the path, which the image shows",
    )
    seed: int = 0


class LcaiConfig(BaseModel):
    """All parameters of LCAI: energy (eq 4.19–4.36), GA (§4.3, §4.5.4), GVF + snake (§4.4)."""

    model_config = ConfigDict(extra="forbid")
    # energy
    epsilon: float = Field(
        1.0, ge=0, description="ε: weight of E_M (thesis 0.05 in its units; see docs/lcai.md)"
    )
    sigma_px: float = Field(1.5, gt=0, description="σ_p of the Gaussian match residual, pixels (eq 4.34)")
    outlier_ratio: float = Field(0.2, gt=0, lt=1, description="ε of eq 4.34: uniform outlier share")
    n_points: int = Field(48, ge=4, description="N_p pixels sampled per submap (eq 4.36)")
    start_sigma_m: float = Field(
        1.0, ge=0, description="prior on L(0) around the known start, metres (0 = free L(0), as the thesis)"
    )
    start_sigma_rad: float = Field(0.05, gt=0, description="heading part of the L(0) prior")
    loop_weight: float = Field(1.0, ge=0, description="w of the loop penalty C (eq 4.28)")
    loop_sigma_m: float = Field(0.5, gt=0, description="translational scale of the loop penalty")
    loop_sigma_rad: float = Field(0.05, gt=0, description="rotational scale of the loop penalty")
    loop_trunc: float = Field(3.0, gt=0, description="cap of a loop's term, in σ (robust to wrong loops)")
    loop_relation: Literal["register", "coincide"] = Field(
        "register",
        description="pose relation a loop implies: 'register' aligns both clouds, 'coincide' = same origin",
    )
    loop_max_cost: float = Field(
        0.7, gt=0, description="drop a loop whose cloud registration has a higher mean cost (no overlap)"
    )
    loop_window_m: float = Field(6.0, gt=0, description="search window of the loop-relation registration")
    loop_window_rad: float = Field(0.35, gt=0, description="heading window of the loop-relation registration")
    min_coverage: float = Field(
        0.5, ge=0, le=1, description="least share of points that must fall in the image"
    )
    crop_margin_m: float = Field(
        40.0, ge=0, description="work on the image around the chain ± this (0 = all)"
    )
    edge_method: Literal["auto", "canny", "gradient", "structure"] = Field(
        "auto",
        description="edge map: Canny, |∇I|² (4.39), 'structure' = outline of the legend's building grey "
        "(roadmaps), 'auto' = 'structure' when the legend is known (legend.py), else 'gradient'",
    )
    structure_gray: tuple[float, float] | None = Field(
        None, description="grey band (low, high) of the buildings in a roadmap's legend ('structure')"
    )
    blur_px: float = Field(2.0, ge=0, description="Gaussian blur of the image before edge detection")
    # on-road term (extension, road.py)
    road_term: Literal["auto", "on", "off"] = Field(
        "auto", description="on-road likelihood of the vehicle's path; 'auto' = on when the legend is known"
    )
    road_gray: tuple[float, float] | None = Field(None, description="grey band (low, high) of the roads")
    road_weight: float = Field(
        6.0, ge=0, description="w_road: weight of the on-road term (its road_points stand for a whole path)"
    )
    road_points: int = Field(16, ge=1, description="path points per submap scored by the on-road term")
    # genetic algorithm
    population: int = Field(150, ge=4)
    generations: int = Field(350, ge=1)
    p_crossover: float = Field(0.65, ge=0, le=1)
    p_mutation: float = Field(0.025, ge=0, le=1)
    elite: int = Field(2, ge=0, description="best chromosomes copied unchanged (0 = thesis)")
    temperature: float = Field(
        10.0, gt=0, description="fitness exp(-E/T); T=1 is eq 4.31 literally (selection then greedy)"
    )
    range_sigma: float = Field(3.0, gt=0, description="gene range: ±range_sigma·sqrt(P_s) around odometry")
    range_L0_px: int = Field(6, ge=0, description="gene range of L(0) translation, pixels")
    range_L0_deg: int = Field(3, ge=0, description="gene range of L(0) heading, degrees")
    ga_init: Literal["greedy", "random"] = Field("greedy", description="initial population (see ga.py)")
    ga_init_candidates: int = Field(24, ge=1, description="candidates per submap of the greedy init")
    ga_init_temperature: float = Field(3.0, gt=0, description="softness of the greedy init picks")
    ga_sigma_px: float = Field(
        3.0, gt=0, description="σ_p of the GA's coarse match cost (snake uses sigma_px)"
    )
    converge_generations: int = Field(40, ge=1, description="stop when best fitness unchanged this long")
    converge_rtol: float = Field(1e-4, ge=0)
    seed: int = 0
    # GVF + snake
    gvf_mu: float = Field(0.2, gt=0, description="μ of eq 4.41")
    gvf_solver: Literal["sparse", "gmg", "amg", "splu", "explicit"] = Field(
        "sparse",
        description="GVF solver: 'sparse' = exact steady state by the fastest exact method (geometric "
        "multigrid, 'gmg'); 'amg' (pyamg Ruge–Stüben, the old default), 'splu' (direct), 'explicit' (thesis)",
    )
    gvf_iterations: int = Field(160, ge=1, description="iterations of the explicit GVF solver (thesis 160)")
    snake_iterations: int = Field(30, ge=0, description="maximum snake iterations (thesis converges in 6)")
    snake_step_px: float = Field(1.0, gt=0, description="largest translation per snake iteration, pixels")
    snake_torque: bool = Field(True, description="also rotate submaps by the torque of the GVF field")
    snake_tol_px: float = Field(0.02, ge=0, description="balance: stop when no submap moves more than this")
    stages: Literal["ga+snake", "ga", "snake", "none"] = "ga+snake"
