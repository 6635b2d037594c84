"""Simulator of laser + odometry runs with ground truth and a georeferenced top-view image.

Two worlds: the cross-country jungle of thesis §3.6.2 (tracks through unstructured vegetation, no
landmarks) and a real OpenStreetMap road graph with building outlines (LCAI, §4.5). One or more
vehicles drive revisiting routes; see `docs/simulator.md`. Entry points:

    from hiermap.sim import JungleConfig, simulate_jungle
    runs = simulate_jungle(JungleConfig(seed=3, vehicles=2))   # list[SimResult], one per vehicle
"""

from hiermap.sim.config import ImageConfig, JungleConfig, LaserConfig, MotionConfig, OdometryConfig, OsmConfig
from hiermap.sim.simulate import OSM_ATTRIBUTION, SimResult, simulate_jungle, simulate_osm

__all__ = [
    "OSM_ATTRIBUTION", "ImageConfig", "JungleConfig", "LaserConfig", "MotionConfig", "OdometryConfig",
    "OsmConfig", "SimResult", "simulate_jungle", "simulate_osm",
]
