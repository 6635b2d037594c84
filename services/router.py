"""The embedded Zenoh router: a plain Python process in mode "router" (no zenohd binary needed).

Listens on loopback by default with multicast scouting off; every service connects to it in client
mode. It holds no state of its own: pub/sub, queries and liveliness are routed through it. The
process runs until SIGINT/SIGTERM and then closes its session (so it exits promptly).
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path
from typing import Any

from services.process import install_stop_handlers, parent_alive
from services.session import DEFAULT_ENDPOINT, open_session, zenoh_config

log = logging.getLogger(__name__)


def run_router(
    listen: str = DEFAULT_ENDPOINT,
    config_file: str | Path | None = None,
    ready: threading.Event | None = None,
    stop: threading.Event | None = None,
    overrides: dict[str, Any] | None = None,
) -> None:
    """Serve as the router on `listen` until `stop` is set or the process gets SIGINT/SIGTERM;
    `overrides`: zenoh config key -> value, applied over the file and the defaults."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        install_stop_handlers(stop)
    conf = zenoh_config(mode="router", listen=listen, config_file=config_file, overrides=overrides)
    with open_session(conf) as session:
        log.info("router %s listening on %s", session.zid(), listen)
        print(f"hiermap router listening on {listen}", flush=True)
        if ready is not None:
            ready.set()
        parent = os.environ.get("HIERMAP_PARENT_PID")
        while not stop.wait(0.5):
            if parent and not parent_alive(int(parent)):
                log.warning("router: parent process %s is gone, stopping", parent)
                break
    log.info("router stopped")
