"""The service self-report message: Diagnostics (counters, rejections by reason, latencies)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from schemas.base import WireMessage
from schemas.msg_common import (
    Seq,
    VehicleName,
)


class Diagnostics(WireMessage):
    """What one service says about itself: counters, rejected inputs by reason, latency statistics
    (milliseconds over the last reporting window). Wire-only (no core type)."""

    SCHEMA = "hiermap.Diagnostics"
    VERSION = 1

    vehicle: VehicleName
    service: VehicleName
    seq: Seq
    stamp_s: float
    counters: dict[str, int] = Field(default_factory=dict)
    rejected: dict[str, int] = Field(default_factory=dict)
    latency_count: Annotated[int, Field(ge=0)] = 0
    latency_mean_ms: Annotated[float, Field(ge=0.0)] = 0.0
    latency_p50_ms: Annotated[float, Field(ge=0.0)] = 0.0
    latency_p99_ms: Annotated[float, Field(ge=0.0)] = 0.0
    latency_max_ms: Annotated[float, Field(ge=0.0)] = 0.0
