"""`hiermap bench transport`: zenoh alone, the burst a `--rate max` replay starts with.

At the start of a replay the ingest puts a window of frame batches at once, and the first samples
took up to tens of milliseconds to reach the stages' main loops: zenoh's implicit shared memory,
which the project's sessions now turn off (services/session.py; docs/services.md, "Shared memory
off"). This bench reproduces such a burst without hiermap's stages, `--set
transport/shared_memory/enabled=true` as it was before.
It runs the project's router (`hiermap router`, optionally with zenoh config overrides), a number of
subscriber processes with FIFO channels (as `services.inbox`), and one client that puts a burst of
samples at once (BLOCK, reliable, as `services.journal.Output`) after a quiet period. It reports
put → `recv()` per sample and subscriber. Every subscriber acknowledges a warm-up sample first
(through a queue, with a deadline) before the quiet period and the burst.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import queue
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from hiermap.errors import InputError
from services.session import open_session, parse_overrides, zenoh_config

KEY = "hiermap/bench/transport"
WARM = -1  # the seq of the warm-up samples


def _subscriber(endpoint: str, n: int, ready: Any, out: Any, overrides: dict[str, Any]) -> None:
    import zenoh

    with open_session(zenoh_config(connect=endpoint, overrides=overrides)) as session:
        sub = session.declare_subscriber(KEY, zenoh.handlers.FifoChannel(4096))
        got: list[tuple[int, float]] = []
        warm = False
        while len(got) < n:
            sample = sub.recv()
            t = time.monotonic()
            seq = int.from_bytes(sample.payload.to_bytes()[:8], "little", signed=True)
            if seq == WARM:
                if not warm:
                    warm = True
                    ready.put(1)
                continue
            got.append((seq, t))
        out.put(got)


def burst(endpoint: str, subscribers: int, samples: int, size_bytes: int, quiet_s: float,
          deadline_s: float = 60.0, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """One burst through the router at `endpoint`: {"put_ms": per sample, the time its put blocked;
    "recv_ms": per subscriber, put → recv per sample}, monotonic clock (one for the machine).
    `overrides`: zenoh config settings of the clients' sessions (the subscribers' and the putter's)."""
    import zenoh

    overrides = overrides or {}
    ctx = mp.get_context("spawn")
    ready, out = ctx.Queue(), ctx.Queue()
    procs = [ctx.Process(target=_subscriber, args=(endpoint, samples, ready, out, overrides), daemon=True)
             for _ in range(subscribers)]
    for p in procs:
        p.start()
    try:
        with open_session(zenoh_config(connect=endpoint, overrides=overrides)) as session:
            pub = session.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.BLOCK,
                                            reliability=zenoh.Reliability.RELIABLE)
            warm = WARM.to_bytes(8, "little", signed=True)
            acked, end = 0, time.monotonic() + deadline_s
            while acked < subscribers:  # warm-up until every subscriber got one (condition, deadline)
                if time.monotonic() > end:
                    raise InputError(f"bench transport: {subscribers - acked} subscriber(s) got nothing "
                                     f"in {deadline_s:g} s")
                pub.put(warm)
                with contextlib.suppress(queue.Empty):  # none yet: put another warm-up sample
                    acked += ready.get(timeout=0.05)
            time.sleep(quiet_s)  # the measured condition: a burst after this much quiet, as a replay's start
            puts: list[tuple[float, float]] = []
            pad = b"x" * max(0, size_bytes - 8)
            for k in range(samples):
                t0 = time.monotonic()
                pub.put(k.to_bytes(8, "little", signed=True) + pad)
                puts.append((t0, time.monotonic()))
            try:
                recv = [out.get(timeout=deadline_s) for _ in procs]
            except queue.Empty:
                raise InputError(f"bench transport: a subscriber did not receive all {samples} samples in "
                                 f"{deadline_s:g} s") from None
    finally:
        for p in procs:
            p.join(5.0)
            if p.is_alive():
                p.kill()
    return {
        "put_ms": [(b - a) * 1e3 for a, b in puts],
        "recv_ms": [[(t - puts[seq][0]) * 1e3 for seq, t in sorted(got)] for got in recv],
    }


def run_transport(subscribers: int = 3, samples: int = 8, size_bytes: int = 67_000, repeat: int = 4,
                  quiet_s: float = 1.0, router_set: list[str] | None = None,
                  as_json: bool = False, every_set: list[str] | None = None) -> list[dict[str, Any]]:
    """`repeat` bursts, each through a fresh router (`hiermap router`); zenoh config settings
    KEY=JSON of the router (`router_set`) and of every session, router and clients (`every_set`);
    prints a table (or JSON) of the first and last sample's latency."""
    from services.launcher import ProcessGroup, free_endpoint

    if min(subscribers, samples, repeat) < 1 or size_bytes < 8 or quiet_s < 0:
        raise InputError(f"bench transport: need --subscribers, --samples, --repeat >= 1, --size-bytes >= 8 "
                         f"and --quiet-s >= 0 (got {subscribers}, {samples}, {repeat}, {size_bytes}, "
                         f"{quiet_s})")
    clients = parse_overrides(every_set or [], "--set")
    overrides = {**clients, **parse_overrides(router_set or [], "--router-set")}
    sets = [arg for key, value in overrides.items() for arg in ("--set", f"{key}={json.dumps(value)}")]
    results = []
    with tempfile.TemporaryDirectory(prefix="hiermap-transport-") as tmp:
        for _ in range(repeat):
            endpoint = free_endpoint()
            group = ProcessGroup(Path(tmp))
            try:
                group.start_router(endpoint, 60.0, sets)
                results.append(burst(endpoint, subscribers, samples, size_bytes, quiet_s, overrides=clients))
            finally:
                group.stop_all()
    _print(results, subscribers, samples, size_bytes, overrides, clients, as_json)
    return results


def _print(results: list[dict[str, Any]], subscribers: int, samples: int, size_bytes: int,
           overrides: dict[str, Any], clients: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps({"subscribers": subscribers, "samples": samples, "size_bytes": size_bytes,
                          "router_set": overrides, "client_set": clients, "bursts": results}, indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    title = (f"zenoh burst through the router: {samples} x {size_bytes} B to {subscribers} subscriber(s)"
             + (f", router {overrides}" if overrides else "") + (f", clients {clients}" if clients else ""))
    table = Table(title=title)
    for col in ("burst", "first sample ms (max over subs)", "last sample ms (max)", "median sample ms",
                "longest put ms"):
        table.add_column(col, justify="right")
    for i, r in enumerate(results, 1):
        recv = r["recv_ms"]
        table.add_row(str(i), f"{max(s[0] for s in recv):.1f}", f"{max(s[-1] for s in recv):.1f}",
                      f"{statistics.median(x for s in recv for x in s):.1f}", f"{max(r['put_ms']):.1f}")
    Console().print(table)
