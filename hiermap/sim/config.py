"""Configuration of the simulator: one pydantic model per stage, defaults that run with no file.

The jungle world follows the test field of thesis §3.6.2 (a tracked vehicle on forest tracks through
unstructured tropical vegetation, speedometer + compass odometry, a SICK-like 2D laser); the OSM world
follows the LCAI data note (`osm_roadmap_fixtures/SOURCES.md`): a UGV on a real road graph with
building outlines as the only laser targets. Every random quantity is drawn from a named
`numpy.random.Generator` stream derived from `seed` (see `rng.py`), never from a global RNG.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LaserConfig(_Strict):
    """A SICK LMS-like planar scanner mounted at the vehicle origin, looking forward."""

    n_beams: int = Field(361, ge=2, le=4096)
    angle_min_rad: float = Field(-math.pi / 2, ge=-math.pi, le=math.pi)
    angle_increment_rad: float = Field(math.pi / 360, gt=0.0)
    max_range_m: float = Field(40.0, gt=1.0, le=200.0)
    range_noise_std_m: float = Field(0.02, ge=0.0, le=1.0)
    dropout_prob: float = Field(0.005, ge=0.0, le=0.5, description="beam returns max range")
    spurious_prob: float = Field(0.001, ge=0.0, le=0.5, description="beam returns a uniform random range")
    sensor_height_m: float = Field(1.0, gt=0.0, description="height above ground (ground returns)")
    pitch_std_deg: float = Field(0.7, ge=0.0, le=10.0, description="uneven-ground pitch/roll (OU process)")

    @model_validator(mode="after")
    def _fov(self) -> LaserConfig:
        fov = (self.n_beams - 1) * self.angle_increment_rad
        if self.angle_min_rad + fov > math.pi + 1e-9:
            raise ValueError(
                f"angle_min_rad + (n_beams-1)*angle_increment_rad = {self.angle_min_rad + fov:.4f} > pi: "
                "the field of view must lie inside [-pi, pi]"
            )
        return self


class OdometryConfig(_Strict):
    """Speedometer + compass odometry (thesis §3.6.1: the tracked vehicle has no wheel odometry)."""

    speed_scale_std: float = Field(0.02, ge=0.0, le=0.5, description="per-run speedometer scale error")
    speed_noise_std_mps: float = Field(0.05, ge=0.0, le=5.0)
    compass_noise_std_deg: float = Field(0.3, ge=0.0, le=30.0, description="white noise per reading")
    compass_bias_walk_deg_per_sqrt_s: float = Field(0.1, ge=0.0, le=10.0, description="bias random walk")


class MotionConfig(_Strict):
    """How the vehicle drives its route: speed profile, smoothing of turns, frame rate."""

    rate_hz: float = Field(10.0, gt=0.0, le=100.0)
    speed_mps: float = Field(3.0, gt=0.1, le=30.0)
    speed_variation: float = Field(0.1, ge=0.0, le=0.5, description="slow relative speed changes")
    max_lateral_accel_mps2: float = Field(0.6, gt=0.0)
    accel_mps2: float = Field(0.5, gt=0.0)
    turn_smoothing_m: float = Field(3.0, ge=0.0, le=20.0, description="Gaussian smoothing of the path")
    lateral_offset_std_m: float = Field(0.7, ge=0.0, le=5.0, description="wander across the road")
    yaw_wobble_std_deg: float = Field(1.5, ge=0.0, le=20.0, description="heading wobble (uneven track)")
    pivot_rate_dps: float = Field(30.0, gt=0.0, description="turn-in-place rate at U-turns")


class ImageConfig(_Strict):
    """The georeferenced top-view image (UAV photo / roadmap) and its degradations (thesis §4.5.8)."""

    m_per_px: float = Field(1.0, gt=0.05, le=20.0)
    margin_m: float = Field(30.0, ge=0.0)
    blur_px: float = Field(0.0, ge=0.0, le=50.0, description="Gaussian blur sigma in pixels")
    noise_std: float = Field(0.0, ge=0.0, le=128.0, description="additive Gaussian noise, grey levels")
    offset_m: tuple[float, float] = Field((0.0, 0.0), description="misregistration of the georeference")
    rotation_deg: float = Field(0.0, ge=-45.0, le=45.0, description="misregistration about the centre")


class JungleConfig(_Strict):
    """The cross-country jungle world (thesis §3.6.2) and the run(s) through it."""

    seed: int = Field(0, ge=0)
    vehicles: int = Field(1, ge=1, le=4)
    length_m: float = Field(1000.0, gt=10.0, le=100_000.0, description="route length per vehicle")
    n_frames: int | None = Field(None, ge=2, description="if set, stop after this many frames instead")
    world_size_m: float = Field(400.0, ge=100.0, le=5000.0)
    junction_spacing_m: float = Field(100.0, ge=30.0)
    road_half_width_m: float = Field(2.5, gt=0.5, le=10.0)
    road_wiggle_m: float = Field(8.0, ge=0.0, le=50.0)
    edge_margin_min_m: float = Field(0.3, ge=0.0)
    edge_margin_max_m: float = Field(4.0, ge=0.0)
    trunk_density_per_m2: float = Field(0.6, ge=0.0, le=2.0)
    trunk_radius_mean_m: float = Field(0.18, gt=0.01, le=2.0)
    bush_density_per_m2: float = Field(0.05, ge=0.0, le=1.0)
    n_clearings: int = Field(6, ge=0, le=200)
    laser: LaserConfig = LaserConfig()
    odometry: OdometryConfig = OdometryConfig()
    motion: MotionConfig = MotionConfig()
    image: ImageConfig = ImageConfig()

    @model_validator(mode="after")
    def _margins(self) -> JungleConfig:
        if self.edge_margin_max_m < self.edge_margin_min_m:
            raise ValueError(
                f"edge_margin_max_m={self.edge_margin_max_m} < edge_margin_min_m={self.edge_margin_min_m}"
            )
        return self


class OsmConfig(_Strict):
    """A UGV on a real OpenStreetMap road graph; laser targets are building outlines."""

    seed: int = Field(0, ge=0)
    vehicles: int = Field(1, ge=1, le=4)
    length_m: float = Field(1500.0, gt=50.0, le=100_000.0)
    n_frames: int | None = Field(None, ge=2)
    window_m: float = Field(600.0, ge=100.0, description="half-size of the square the route stays in")
    road_width_m: float = Field(6.0, gt=0.5, description="rendered road width")
    lateral_limit_m: float = Field(1.5, ge=0.0, description="max wander off the road centreline")
    laser: LaserConfig = LaserConfig(max_range_m=50.0)
    odometry: OdometryConfig = OdometryConfig()
    motion: MotionConfig = MotionConfig(speed_mps=4.0, lateral_offset_std_m=0.5)
    image: ImageConfig = ImageConfig()
