"""`BurstGate`: hold off-path work while a stream arrives faster than a live sensor could send it.

The verify stage (services/verify.py) asks it before each seq (its `ready` rule): during a replay
faster than real time, or a catch-up, verify receives and validates but does not run its ICP in the
idle gaps of the frame → belief path, and works the queue off once the burst ends (docs/services.md,
"Verify holds bursts"). An arrival is timed when the stage validates it, as the runtime takes it
from the inbox (a stage that was starved drains a clump at once: a hold of at most window/above_hz).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable


class BurstGate:
    """Says whether to hold off-path work: while the last `window` arrivals came faster than
    `above_hz` (they span less than window/above_hz seconds, up to now) and fewer than `max_backlog`
    frames wait. A paced stream never holds it (75 Hz: 32 beliefs span 0.43 s > 0.16 s)."""

    def __init__(
        self, above_hz: float, max_backlog: int, window: int = 32, clock: Callable[[], float] = time.monotonic
    ):
        self.span_s = window / above_hz if above_hz > 0 else 0.0
        self.max_backlog = max_backlog
        self.clock = clock
        self.times: deque[float] = deque(maxlen=window)
        self.bursts = 0  # holds begun
        self.held_s = 0.0  # wall time held, summed
        self._held_since: float | None = None

    def arrived(self) -> None:
        self.times.append(self.clock())

    def hold(self, backlog: int) -> bool:
        now = self.clock()
        times = self.times
        held = (
            self.span_s > 0
            and backlog < self.max_backlog
            and len(times) == times.maxlen
            and now - times[0] < self.span_s
        )
        if held and self._held_since is None:
            self.bursts += 1
            self._held_since = now
        elif not held and self._held_since is not None:
            self.held_s += now - self._held_since
            self._held_since = None
        return held
