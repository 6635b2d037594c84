"""Named, independent random streams derived from one seed (determinism of the simulator).

Each consumer (world, image, route/noise of vehicle k, ...) gets its own `numpy.random.Generator`
from `SeedSequence([seed, stream_id, vehicle])`, so adding draws to one stage never changes another
stage's numbers, and vehicle 2's route does not depend on how many frames vehicle 1 has.
"""

from __future__ import annotations

import numpy as np

WORLD = 1
IMAGE = 2
ROUTE = 3
MOTION = 4
ODOMETRY = 5
LASER = 6


def stream(seed: int, stream_id: int, vehicle: int = 0) -> np.random.Generator:
    """Return the generator of stream `stream_id` for vehicle index `vehicle` (0-based)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream_id), int(vehicle)]))
