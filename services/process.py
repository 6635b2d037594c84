"""Process hygiene shared by the router and every service: stop on SIGINT/SIGTERM exactly once,
and stop when the supervising launcher is gone (no orphans)."""

from __future__ import annotations

import os
import signal
import threading
from typing import Any


def install_stop_handlers(stop: threading.Event) -> None:
    """SIGINT/SIGTERM set `stop`, once. A second signal arriving while the first handler is inside
    `Event.set()` (it holds the Event's lock) must not call it again: that deadlocks the process."""
    fired = [False]

    def handler(signum: int, frame: Any) -> None:
        if fired[0]:
            return
        fired[0] = True
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, handler)


def parent_alive(pid: int | None) -> bool:
    """False once the supervising process (`hiermap up`) has died, so no orphan outlives it."""
    if pid is None:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
