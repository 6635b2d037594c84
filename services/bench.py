"""`hiermap bench pipeline`: throughput and end-to-end latency through the processes, beside the
offline runner on the same recording in the same run.

1. offline: `run_batch` over the frames in a child process with the services' environment (one BLAS
   thread), timed around the loop only → frames/s;
2. throughput: router + stages + recorder as processes, the ingest at `--rate max` (credit window)
   → frames/s between the first frame published and the last belief received (ingest's clock);
3. latency: a fresh system, the ingest at a fixed `--hz` (75 by default) → p50/p99 of ingest
   publish → belief received, both stamped by the ingest's monotonic clock.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from typing import Any

from services.catalog import PIPELINE
from services.launcher import child_env, start_system

TARGETS = {"throughput_fps": 1000.0, "latency_p50_ms": 5.0, "latency_p99_ms": 20.0, "ratio": 0.5}


def offline_fps(recording: str, limit: int | None) -> dict[str, float]:
    code = (
        "import json, sys, time\n"
        "from schemas.recording import read_frames\n"
        "from hiermap.pipeline import run_batch\n"
        f"frames = list(read_frames({recording!r}))[:{limit or 'None'}]\n"
        "t = time.perf_counter(); out = run_batch(frames, skip_rejected=True); dt = time.perf_counter() - t\n"
        "print(json.dumps({'frames': len(frames), 'seconds': dt, 'fps': len(frames) / dt}))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=child_env(), check=True
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def distributed(recording: str, args: list[str], timeout_s: float = 600.0) -> dict[str, Any]:
    with start_system(["ugv1"]) as system:
        system.start_service(
            "ingest", "ugv1", ["--replay", recording, "--wait-for", ",".join(PIPELINE), *args]
        )
        obs = system.observer
        obs.wait_for(
            lambda: obs.counter("ugv1/ingest", "done", 0) == 1, timeout_s, "ingest done", system.group.check
        )
        d = obs.diag["ugv1/ingest"]
        # the final diag is published at once when done; its latency stats cover the last 2000 frames
        frames = int(d.counters["frames"])
        seconds = d.counters["replay_ms"] / 1e3
        return {
            "frames": frames,
            "seconds": seconds,
            "fps": frames / seconds if seconds else 0.0,
            "latency_p50_ms": d.latency_p50_ms,
            "latency_p99_ms": d.latency_p99_ms,
            "latency_max_ms": d.latency_max_ms,
            "latency_count": d.latency_count,
        }


def run_bench(
    recording: str,
    hz: float = 75.0,
    latency_frames: int = 600,
    limit: int | None = None,
    as_json: bool = False,
) -> dict[str, Any]:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    t0 = time.monotonic()
    off = offline_fps(recording, limit)
    thr = distributed(recording, ["--rate", "max"] + (["--limit", str(limit)] if limit else []))
    lat = distributed(recording, ["--hz", str(hz), "--limit", str(latency_frames)])
    ratio = thr["fps"] / off["fps"] if off["fps"] else 0.0
    result = {
        "recording": recording,
        "offline": off,
        "throughput": thr,
        "latency": lat,
        "ratio": ratio,
        "hz": hz,
        "bench_s": time.monotonic() - t0,
    }
    if as_json:
        print(json.dumps(result, indent=1))
        return result
    table = Table(title=f"hiermap bench pipeline — {recording}")
    for col in ("measure", "value", "target", "met"):
        table.add_column(col)

    def row(name: str, value: float, target: float, higher: bool, fmt: str = "{:.1f}") -> None:
        met = value >= target if higher else value <= target
        table.add_row(
            name, fmt.format(value), ("≥ " if higher else "≤ ") + fmt.format(target), "yes" if met else "no"
        )

    row(f"offline run_batch frames/s ({off['frames']} frames)", off["fps"], 0.0, True)
    row(
        f"distributed frames/s at --rate max ({thr['frames']} frames)",
        thr["fps"],
        TARGETS["throughput_fps"],
        True,
    )
    row("distributed / offline throughput", ratio, TARGETS["ratio"], True, "{:.2f}")
    row(
        f"latency p50 ms at {hz:g} Hz ({lat['latency_count']} frames)",
        lat["latency_p50_ms"],
        TARGETS["latency_p50_ms"],
        False,
        "{:.2f}",
    )
    row(f"latency p99 ms at {hz:g} Hz", lat["latency_p99_ms"], TARGETS["latency_p99_ms"], False, "{:.2f}")
    console.print(table)
    return result


def fleet_load(
    recording: str, vehicles: list[str], limit: int | None = None, timeout_s: float = 900.0
) -> dict:
    """`hiermap bench fleet`: every vehicle replays `recording` at `--rate max` at once through its
    own stages on one router; per vehicle frames/s and lost frames (published by ingest but with no
    belief from bayes, after the replay's end and a settling deadline), plus the aggregate rate."""
    with start_system(vehicles) as system:
        args = ["--replay", recording, "--wait-for", ",".join(PIPELINE), "--rate", "max"]
        args += ["--limit", str(limit)] if limit else []
        t0 = time.monotonic()
        for v in vehicles:
            system.start_service("ingest", v, args)
        obs = system.observer

        def all_done() -> bool:
            return all(obs.counter(f"{v}/ingest", "done", 0) == 1 for v in vehicles)

        obs.wait_for(all_done, timeout_s, "every ingest done", system.group.check)
        wall_s = time.monotonic() - t0

        def settled() -> bool:  # the bayes diag (periodic) has caught up with every published frame
            return all(
                obs.counter(f"{v}/bayes", "processed", 0) >= obs.counter(f"{v}/ingest", "published_frames", 0)
                for v in vehicles
            )

        with contextlib.suppress(Exception):  # not settled in time: reported below as lost frames
            obs.wait_for(settled, 30.0, "bayes diag caught up", system.group.check)
        per: dict[str, dict[str, float]] = {}
        for v in vehicles:
            published = obs.counter(f"{v}/ingest", "published_frames", 0)
            beliefs = obs.counter(f"{v}/bayes", "processed", 0)
            replay_s = obs.counter(f"{v}/ingest", "replay_ms", 0) / 1e3
            per[v] = {
                "frames": obs.counter(f"{v}/ingest", "frames", 0),
                "published": published,
                "beliefs": beliefs,
                "lost": max(published - beliefs, 0),
                "replay_s": replay_s,
                "fps": published / replay_s if replay_s else 0.0,
            }
    total = sum(p["published"] for p in per.values())
    return {
        "recording": recording,
        "vehicles": per,
        "aggregate_fps": total / max(max(p["replay_s"] for p in per.values()), 1e-9),
        "wall_s": wall_s,
        "lost": sum(p["lost"] for p in per.values()),
    }


def print_fleet_load(result: dict, as_json: bool = False) -> None:
    from rich.console import Console
    from rich.table import Table

    if as_json:
        print(json.dumps(result, indent=1))
        return
    table = Table(title=f"hiermap bench fleet — {result['recording']}, all vehicles at --rate max")
    for col in ("vehicle", "frames published", "beliefs", "lost", "replay s", "frames/s"):
        table.add_column(col, justify="right")
    for v, p in result["vehicles"].items():
        table.add_row(v, str(p["published"]), str(p["beliefs"]), str(p["lost"]), f"{p['replay_s']:.2f}",
                      f"{p['fps']:.0f}")
    table.add_row("all", "", "", str(result["lost"]), "", f"{result['aggregate_fps']:.0f}")
    Console().print(table)
