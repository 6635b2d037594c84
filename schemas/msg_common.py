"""Shared pieces of the message modules: size caps, field aliases, array conversion helpers."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import Field

from hiermap import types as core
from schemas.fields import Name

MAX_BEAMS = 8192
MAX_TOPK = 64
MAX_SUBMAPS = 100_000
MAX_EXEMPLARS = 1_000_000  # stored exemplar frames in an EigenModel (one per ~2 m of travel)
MAX_EIGEN_DIM = 256
MAX_CLOUD_POINTS = 2_000_000
MAX_IMAGE_BYTES = 32 * 2**20
PROB_TOL = 1e-6  # probabilities may exceed 1 by float rounding, never by more

VehicleName = Annotated[str, Name()]
Seq = Annotated[int, Field(ge=0)]
NodeId = Annotated[int, Field(ge=core.NO_NODE)]
Prob = Annotated[float, Field(ge=0.0, le=1.0 + PROB_TOL)]


def _f64(x: Any) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


def _i64(x: Any) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.int64)
