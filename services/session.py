"""Zenoh session helper shared by every process: one place that turns settings into a `zenoh.Config`.

Precedence (lowest to highest): zenoh defaults, the JSON5 file from `$ZENOH_CONFIG` or
`--zenoh-config FILE`, then explicit options (`mode`, `--connect ENDPOINT`, `--listen ENDPOINT`).
Clients get multicast scouting off and an explicit `connect` endpoint, so the same command works on
loopback and on a Docker bridge (which carries no multicast). `open_session` turns zenoh's "no router
reachable" failure into a one-line `TransportError` that names the endpoint and says how to fix it.

Router restarts: a client whose router goes away keeps its session and reconnects on its own (zenoh
1.10.2, checked here: its subscribers, queryables and liveliness tokens are re-declared), retrying
every `RECONNECT_RETRY` period (0.2 s doubling to 1 s, instead of zenoh's 1 s doubling to 4 s), so
the clients were back 0.5-1.5 s after the new router listened (3.4 s once, under heavy load).
Samples published while the router is away are dropped, not queued (`put` returns at once even with
`CongestionControl.BLOCK`): the services recover them from the producers' journals
(services/stage.py, resync). Opening a session
still fails at once when no router is there (`connect/timeout_ms` 0; deployments set -1 in their
JSON5 file to wait for the router instead).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import zenoh

from hiermap.errors import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
RECONNECT_RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}


class TransportError(ConfigError):
    """The Zenoh network could not be reached or configured."""


def zenoh_config(
    *,
    mode: str | None = None,
    connect: str | list[str] | None = None,
    listen: str | list[str] | None = None,
    config_file: str | Path | None = None,
    timestamping: bool = False,
) -> zenoh.Config:
    """Build the session config. `connect`/`listen` accept one endpoint or a list (`tcp/host:port`)."""
    path = config_file or os.environ.get("ZENOH_CONFIG")
    if path:
        if not Path(path).is_file():
            raise TransportError(
                f"zenoh config file {str(path)!r} does not exist (set --zenoh-config or ZENOH_CONFIG)"
            )
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise TransportError(f"zenoh config file {str(path)!r} is invalid: {zenoh_reason(exc)}") from exc
    else:
        conf = zenoh.Config()
    if mode is None and not path:
        mode = "client"  # a config file keeps its own mode unless one is asked for explicitly
    if mode is not None:
        if mode not in ("client", "peer", "router"):
            raise TransportError(f"zenoh mode {mode!r} is not one of client, peer, router")
        _insert(conf, "mode", mode)
    if not path:
        _insert(conf, "scouting/multicast/enabled", False)
        if mode == "client":
            _insert(conf, "connect/retry", RECONNECT_RETRY)
    if connect is None and mode == "client" and not path:
        connect = DEFAULT_ENDPOINT
    if connect:
        _insert(conf, "connect/endpoints", [connect] if isinstance(connect, str) else list(connect))
    if listen:
        _insert(conf, "listen/endpoints", [listen] if isinstance(listen, str) else list(listen))
    if timestamping:
        _insert(conf, "timestamping/enabled", True)
    return conf


def _insert(conf: zenoh.Config, key: str, value: object) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise TransportError(f"zenoh config {key}={value!r} rejected: {zenoh_reason(exc)}") from exc


_RUST_WHERE = re.compile(r"\s+at \S+\.rs:\d+\.?")  # zenoh's " at /root/.cargo/…/orchestrator.rs:447."


def zenoh_reason(exc: BaseException) -> str:
    """A zenoh error's message without the Rust source location it carries (not the user's business)."""
    return _RUST_WHERE.sub("", str(exc)).rstrip(" .!") or type(exc).__name__


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """Open a session (use it as a context manager so callbacks stop and the process can exit)."""
    try:
        return zenoh.open(conf)
    except Exception as exc:
        endpoints = conf.get_json("connect/endpoints")
        raise TransportError(
            f"cannot open a zenoh session (connect={endpoints}): {zenoh_reason(exc)}. "
            "Start a router first (`hiermap router`) or pass --connect tcp/HOST:PORT."
        ) from exc
