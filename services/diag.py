"""Diagnostics of one service: counters, rejected inputs by reason, latency; as a `Diagnostics` message.

Published on `<prefix>/<vehicle>/diag` every `diag_period_s` and returned by a `get` on that key.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from typing import Any

from services.join import SeqJoiner
from services.journal import Output

log = logging.getLogger(__name__)


class Diag:
    """Counters of one service: processed, published, rejected by reason, latency (ms)."""

    def __init__(self, service: str, vehicle: str):
        self.service = service
        self.vehicle = vehicle
        self.received = 0
        self.processed = 0
        self.duplicates = 0
        self.rejected: Counter[str] = Counter()
        self.latency_ms: deque[float] = deque(maxlen=2000)
        self.last_seq = -1
        self.started = time.time()
        self.extra: dict[str, Any] = {}

    def reject(self, reason: str, detail: str, stream: str) -> None:
        self.rejected[reason] += 1
        log.warning("%s/%s rejected %s input (%s): %s", self.vehicle, self.service, stream, reason, detail)


def diag_message(d: Diag, joiner: SeqJoiner, outputs: dict[str, Output]) -> Any:
    """The `Diagnostics` message of one service now (negative counters mean "none yet": omitted)."""
    from schemas.messages import Diagnostics

    counters = {
        "cpu_ms": int(time.process_time() * 1e3),
        "received": d.received,
        "processed": d.processed,
        "duplicates": joiner.duplicates,
        "skipped": joiner.skipped,
        "last_seq": d.last_seq,
    }
    waiting = joiner.waiting_for()
    counters["waiting_seq"] = waiting[0] if waiting else -1
    counters["pending"] = len(joiner.pending)
    for stream, out in outputs.items():
        counters[f"published_{stream}"] = out.published
        if out.batches:  # batch samples sent (schemas/batch.py), each with 2+ of those messages
            counters[f"batches_{stream}"] = out.batches
    for k, v in d.extra.items():
        if isinstance(v, dict):
            counters.update({f"{k}_{kk}": int(vv) for kk, vv in v.items()})
        else:
            counters[k] = int(v)
    counters = {k: v for k, v in counters.items() if v >= 0}  # -1 = "none yet": omitted
    lat = sorted(d.latency_ms)

    def pct(q: float) -> float:
        return float(lat[min(len(lat) - 1, int(q * len(lat)))]) if lat else 0.0

    return Diagnostics(
        vehicle=d.vehicle,
        service=d.service,
        seq=max(d.last_seq, 0),
        stamp_s=time.time(),
        counters=counters,
        rejected=dict(d.rejected),
        latency_count=len(lat),
        latency_mean_ms=float(sum(lat) / len(lat)) if lat else 0.0,
        latency_p50_ms=pct(0.5),
        latency_p99_ms=pct(0.99),
        latency_max_ms=float(lat[-1]) if lat else 0.0,
    )
