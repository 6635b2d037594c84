"""Importers: real robot logs turned into the pipeline's input stream of `hiermap.types.Frame`.

* `carmen` — CARMEN text logs (FLASER / RLASER / ROBOTLASER1/2 / ODOM / PARAM), plain or gzipped,
  including the Radish "corrected" (GMapping) layout; see `docs/importers.md`.

The importers are pure: they read a file and return frames plus statistics. Writing an MCAP
recording is the CLI's job (`hiermap import carmen`).
"""

from hiermap.importers.carmen import CarmenImportConfig, CarmenLog, read_carmen
from hiermap.importers.carmen_messages import CarmenFormatError
from hiermap.importers.odometry_noise import OdomNoise

__all__ = ["CarmenFormatError", "CarmenImportConfig", "CarmenLog", "OdomNoise", "read_carmen"]
