"""Fleet collaboration: cross-vehicle relocalization against another vehicle's published map (§3.5
applied to a foreign map) with geometric verification against that vehicle's scans, its evaluation,
and the merged map of several vehicles in the image frame."""

from hiermap.fleet.config import CrossLocConfig
from hiermap.fleet.foreign import ForeignMap
from hiermap.fleet.localizer import CrossVehicleLocalizer
from hiermap.fleet.verify import CrossVerifier

__all__ = ["CrossLocConfig", "CrossVehicleLocalizer", "CrossVerifier", "ForeignMap"]
