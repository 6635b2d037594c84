"""Zenoh session helper shared by every process: one place that turns settings into a `zenoh.Config`.

Precedence (lowest to highest): zenoh defaults, the JSON5 file from `$ZENOH_CONFIG` or
`--zenoh-config FILE`, then explicit options (`mode`, `--connect ENDPOINT`, `--listen ENDPOINT`),
then single settings (`overrides`, e.g. `hiermap router --set KEY=JSON`; `parse_overrides`).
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

Shared memory off: without a config file every session (clients and the router) sets
`transport/shared_memory/enabled: false`, so samples travel over the TCP link, never through zenoh's
implicit shared-memory pools (on by default in 1.10.2 for payloads >= 3,072 bytes: the batches of a
`--rate max` replay; each publishing session makes a 16 MB pool at its first one). Measured on this
project's pipeline (docs/services.md, "Shared memory off"): `hiermap bench pipeline` on Intel gave
+19 % frames/s at the median of ten alternated pairs, 0.68 -> 0.78 of the offline runner, 14 % less
CPU a frame; the first sample of a run reaches its stage in about 2 ms instead of up to 24 ms; the
75 Hz latency is unchanged (its samples are below the threshold); and a killed process leaves no
16 MB segment in /dev/shm. Containers do not share /dev/shm anyway. A config file keeps its own
setting.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import zenoh

from hiermap.errors import ConfigError, InputError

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
    overrides: dict[str, Any] | None = None,
) -> zenoh.Config:
    """Build the session config. `connect`/`listen` accept one endpoint or a list (`tcp/host:port`);
    `overrides`: zenoh config key (`transport/link/tx/threads`) -> value, applied last."""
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
        _insert(conf, "transport/shared_memory/enabled", False)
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
    for key, value in (overrides or {}).items():
        _insert(conf, key, value)
    return conf


def parse_overrides(items: list[str], option: str) -> dict[str, Any]:
    """`KEY=JSON` strings (a CLI option's values) -> {key: value}; an InputError names the option
    and the item when one is not `KEY=JSON`."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            parsed = json.loads(value)
        except ValueError:
            parsed = None
        if not sep or not key.strip("/") or parsed is None:
            raise InputError(f"{option} {item!r}: give KEY=JSON, e.g. transport/link/tx/threads=4")
        out[key.strip("/")] = parsed
    return out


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
