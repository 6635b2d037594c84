"""`hiermap bench pipeline`: throughput and end-to-end latency through the processes, beside the
offline runner on the same recording in the same run.

1. offline: `run_batch` over the frames in a child process with the services' environment (one BLAS
   thread), timed around the loop only → frames/s (with and without the verify stage);
2. throughput: router + stages + recorder as processes, the ingest at `--rate max` (credit window)
   → frames/s between the first frame published and the last belief received (ingest's clock; the
   target's figure), and beside it the rate once the pipeline is filled (after the first tenth of
   the frames is acknowledged: the start-up's first batches cost 2-3x the steady state);
3. latency: a fresh system, the ingest at a fixed `--hz` (75 by default) → p50/p99 of ingest
   publish → belief received, both stamped by the ingest's monotonic clock.

Each run also reports the machine beside the system (`services.hoststat`: other processes' CPU and
the hypervisor's steal, as shares of the machine), so a busy run is told from a quiet one.

The verify stage trails the beliefs (off the hot path, its own table): in both runs the bench waits
for its last verification and reports its frames/s, its tail after the last belief, its largest lag
in frames, its diag latency and its `Verifier.step` cost per frame (`verify_figures`). The targets
apply to the frame → belief path only.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from typing import Any

from hiermap.errors import HiermapError, InputError
from services.catalog import PIPELINE
from services.common import replay_info
from services.hoststat import CLK_TCK, HostCpu, host_shares
from services.launcher import child_env, start_system

TARGETS = {"throughput_fps": 1000.0, "latency_p50_ms": 5.0, "latency_p99_ms": 20.0, "ratio": 0.5}


def check_replay(recording: str, hz: float | None = None, counts: dict[str, int | None] | None = None
                 ) -> dict[str, Any]:
    """Validate a bench's recording, replay rate and frame counts (option name -> value, None: not
    given) before any process starts: an InputError naming the option and the value. Returns the
    recording's `recording_info`."""
    if hz is not None and not hz > 0:
        raise InputError(f"--hz {hz}: the replay's frame rate must be > 0 (e.g. 75)")
    for option, n in (counts or {}).items():
        if n is not None and n < 1:
            raise InputError(f"{option} {n}: give at least 1 frame")
    return replay_info(recording, "recording")


def offline_fps(recording: str, limit: int | None, verify: bool = True) -> dict[str, float]:
    """`run_batch` frames/s in a child with the services' BLAS threading; `verify=False` runs the
    pipeline without the verify stage (the frame → belief work alone)."""
    code = (
        "import json, sys, time\n"
        "from schemas.recording import read_frames\n"
        "from hiermap.pipeline import PipelineConfig, run_batch\n"
        f"frames = list(read_frames({recording!r}))[:{limit or 'None'}]\n"
        f"cfg = PipelineConfig.model_validate({{'verify': {{'enabled': {verify!r}}}}})\n"
        "t = time.perf_counter(); out = run_batch(frames, cfg, skip_rejected=True)\n"
        "dt = time.perf_counter() - t\n"
        "print(json.dumps({'frames': len(frames), 'seconds': dt, 'fps': len(frames) / dt}))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=child_env())
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise HiermapError(f"the offline run of {recording!r} failed (exit {res.returncode}): {last}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def process_cpu_s(pid: int) -> float:
    """CPU seconds (user + system, every thread) a live process has used, from /proc/<pid>/stat;
    NaN when the process is gone or /proc is not there."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def cpu_per_frame(before: dict[str, float], after: dict[str, float], frames: int) -> dict[str, float]:
    """Per process: CPU ms per frame between two `process_cpu_s` snapshots (name -> seconds)."""
    return {name: (after[name] - before.get(name, 0.0)) * 1e3 / max(frames, 1) for name in after}


def cpu_snapshot(system: Any) -> dict[str, float]:
    """CPU seconds of every child of the system (router, services, ingest) and of this process
    (the launcher: observer + bench), by child name."""
    snap = {c.name: process_cpu_s(c.proc.pid) for c in system.group.children}
    snap["launcher (observer)"] = time.process_time()
    return snap


def distributed(
    recording: str, args: list[str], timeout_s: float = 600.0, services: tuple[str, ...] = PIPELINE
) -> dict[str, Any]:
    """One replay through router + `services` (default: the whole pipeline) + ingest `args`. Also
    the CPU ms per frame of every process during the replay (`cpu_ms_per_frame`): the services from
    the ingest's start, the ingest itself from its first belief on (its start-up reads and encodes
    the whole recording), so the figures are the steady-state cost of pushing frames through."""
    with start_system(["ugv1"], services=services) as system:
        before = cpu_snapshot(system)
        host0, start = HostCpu.read(), dict(before)
        system.start_service(
            "ingest", "ugv1", ["--replay", recording, "--wait-for", ",".join(services), *args]
        )
        obs = system.observer
        obs.wait_for(lambda: "ugv1" in obs.belief_seq, timeout_s, "the first belief", system.group.check)
        before["ugv1/ingest"] = process_cpu_s(system.children["ugv1/ingest"].proc.pid)
        first_belief = obs.belief_seq.get("ugv1", 0)
        obs.wait_for(
            lambda: obs.counter("ugv1/ingest", "done", 0) == 1, timeout_s, "ingest done", system.group.check
        )
        after, host1 = cpu_snapshot(system), HostCpu.read()
        d = obs.diag["ugv1/ingest"]
        # the final diag is published at once when done; its latency stats cover the last 2000 frames
        frames = int(d.counters["frames"])
        seconds = d.counters["replay_ms"] / 1e3
        # once filled: the rate over the frames acked after the first tenth (the ingest's clock)
        steady_s, steady_frames = d.counters.get("steady_ms", -1) / 1e3, d.counters.get("steady_frames", -1)
        cpu = cpu_per_frame(before, after, frames)
        ingest_frames = max(frames - first_belief, 1)  # the ingest's share: frames after its first belief
        cpu["ugv1/ingest"] = (after["ugv1/ingest"] - before["ugv1/ingest"]) * 1e3 / ingest_frames
        result = {
            "frames": frames,
            "seconds": seconds,
            "fps": frames / seconds if seconds else 0.0,
            # None: every frame was acked with the tenth (a replay too short to have a steady state)
            "steady_fps": steady_frames / steady_s if steady_s > 0 and steady_frames > 0 else None,
            "latency_p50_ms": d.latency_p50_ms,
            "latency_p99_ms": d.latency_p99_ms,
            "latency_max_ms": d.latency_max_ms,
            "latency_count": d.latency_count,
            "cpu_ms_per_frame": cpu,
            "cpu_ms_per_frame_total": sum(v for k, v in cpu.items() if not k.endswith("/verify")),
            # the machine beside the system, from the ingest's start to its end (every process counted
            # from its start, the ingest's start-up too): was it a quiet run?
            "host": host_shares(host0, host1, sum(after[n] - start.get(n, 0.0) for n in after)),
        }
        if "verify" in services:
            result["verify"] = verify_figures(system, int(d.counters["last_frame_seq"]), frames, timeout_s)
        return result


def verify_figures(system: Any, last_seq: int, frames: int, timeout_s: float) -> dict[str, float]:
    """The verify stage, measured apart from the frame → belief path it trails: waits for its last
    verification, then frames/s from the first belief to the last verification (launcher clock),
    the tail after the last belief, the largest lag in frames seen, its diag latency (first input
    part received → verification published) and the CPU time of `Verifier.step` per frame."""
    obs = system.observer
    obs.wait_for(lambda: obs.verify_seq.get("ugv1", -1) >= last_seq, timeout_s, "the last verification",
                 system.group.check)
    obs.wait_for(lambda: obs.counter("ugv1/verify", "last_seq") >= last_seq, 10.0, "the verify diag",
                 system.group.check)
    b0, b1 = obs.seen[("ugv1", "belief")]
    _v0, v1 = obs.seen[("ugv1", "verify")]
    d = obs.diag["ugv1/verify"]
    processed = max(int(d.counters.get("processed", 0)), 1)
    return {
        "fps": frames / (v1 - b0) if v1 > b0 else 0.0,
        "tail_s": max(v1 - b1, 0.0),
        "max_lag_frames": obs.max_verify_lag.get("ugv1", 0),
        "latency_p50_ms": d.latency_p50_ms,
        "latency_p99_ms": d.latency_p99_ms,
        "step_ms": d.counters.get("verify_ms_total", 0) / processed,
        "verified": int(d.counters.get("verified", 0)),
        "held_s": d.counters.get("deferred_ms_total", 0) / 1e3,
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

    check_replay(recording, hz=hz, counts={"--latency-frames": latency_frames, "--limit": limit})
    console = Console()
    t0 = time.monotonic()
    off = offline_fps(recording, limit)
    off_hot = offline_fps(recording, limit, verify=False)
    thr = distributed(recording, ["--rate", "max"] + (["--limit", str(limit)] if limit else []))
    lat = distributed(recording, ["--hz", str(hz), "--limit", str(latency_frames)])
    ratio = thr["fps"] / off["fps"] if off["fps"] else 0.0
    # the frame -> belief path against the offline filter without its verify stage (like for like)
    ratio_hot = thr["fps"] / off_hot["fps"] if off_hot["fps"] else 0.0
    result = {
        "recording": recording,
        "offline": off,
        "offline_without_verify": off_hot,
        "throughput": thr,
        "latency": lat,
        "ratio": ratio,
        "ratio_without_verify": ratio_hot,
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
    row("offline run_batch frames/s without verify", off_hot["fps"], 0.0, True)
    row(
        f"distributed frames/s at --rate max ({thr['frames']} frames)",
        thr["fps"],
        TARGETS["throughput_fps"],
        True,
    )
    steady = thr["steady_fps"]
    table.add_row("  once the pipeline is filled (the last 90 % of the frames; no target)",
                  "—" if steady is None else f"{steady:.1f}", "—", "—")
    row("distributed frame → belief / offline (with verify)", ratio, TARGETS["ratio"], True, "{:.2f}")
    row("distributed frame → belief / offline without verify", ratio_hot, TARGETS["ratio"], True, "{:.2f}")
    row(
        f"latency p50 ms at {hz:g} Hz ({lat['latency_count']} frames)",
        lat["latency_p50_ms"],
        TARGETS["latency_p50_ms"],
        False,
        "{:.2f}",
    )
    row(f"latency p99 ms at {hz:g} Hz", lat["latency_p99_ms"], TARGETS["latency_p99_ms"], False, "{:.2f}")
    console.print(table)
    if "verify" in thr and "verify" in lat:
        console.print(verify_table(thr["verify"], lat["verify"], hz))
    console.print(cpu_table(thr, off_hot))
    console.print(host_line(thr["host"], lat["host"], hz))
    return result


BUSY_PCT = 10.0  # others or steal above this share of the machine: the figures are not a quiet run's


def host_line(thr: dict[str, float], lat: dict[str, float], hz: float) -> str:
    """One line on the machine beside the system in both runs (`services.hoststat`), with a warning
    when it was busy."""
    def part(h: dict[str, float]) -> str:
        return f"other processes {h['others_pct']:.0f} %, stolen by the hypervisor {h['steal_pct']:.0f} %"

    line = f"machine during the runs (share of {os.cpu_count()} CPUs): --rate max: {part(thr)}; " \
        f"{hz:g} Hz: {part(lat)}"
    if any(h[k] > BUSY_PCT for h in (thr, lat) for k in ("others_pct", "steal_pct")):
        line += f"\n[yellow]busy machine (> {BUSY_PCT:g} %): these are not quiet-machine figures; " \
            "rerun when nothing else runs[/yellow]"
    return line


def cpu_table(thr: dict[str, Any], off_hot: dict[str, float]) -> Any:
    """Where the CPU of the --rate max run goes: ms of CPU per frame per process (all its threads),
    the total without verify (it runs SCHED_IDLE on spare CPU, off the frame → belief path) beside
    the offline runner's ms per frame without verify (one process does all the numerics)."""
    from rich.table import Table

    cpu = thr["cpu_ms_per_frame"]
    total = thr["cpu_ms_per_frame_total"]
    table = Table(title=f"CPU ms per frame by process at --rate max ({thr['frames']} frames)")
    for col in ("process", "CPU ms/frame", "share"):
        table.add_column(col, justify="left" if col == "process" else "right")
    for name, ms in sorted(cpu.items(), key=lambda kv: -kv[1]):
        idle = name.endswith("/verify")
        share = "SCHED_IDLE, not in the total" if idle else f"{ms / total:.0%}" if total else ""
        table.add_row(name, f"{ms:.3f}", share)
    table.add_row("total without verify", f"{total:.3f}", "100%")
    if off_hot.get("fps"):
        table.add_row("offline run_batch without verify (one process)", f"{1e3 / off_hot['fps']:.3f}", "")
    return table


def verify_table(thr: dict[str, float], lat: dict[str, float], hz: float) -> Any:
    """The verify stage's own figures (off the hot path: no target, it may trail the beliefs)."""
    from rich.table import Table

    table = Table(title="verify stage (off the frame → belief path; trails the beliefs when slower)")
    for col in ("measure", "at --rate max", f"at {hz:g} Hz"):
        table.add_column(col)
    rows = [
        ("frames/s (first belief → last verification)", "fps", "{:.1f}"),
        ("tail after the last belief, s", "tail_s", "{:.2f}"),
        ("largest lag behind the beliefs, frames", "max_lag_frames", "{:.0f}"),
        ("latency p50 ms (frame in → verification out)", "latency_p50_ms", "{:.2f}"),
        ("latency p99 ms", "latency_p99_ms", "{:.2f}"),
        ("Verifier.step CPU ms/frame", "step_ms", "{:.2f}"),
        ("frames verified (a claim checked)", "verified", "{:.0f}"),
        ("queue held through bursts, s (BurstGate)", "held_s", "{:.2f}"),
    ]
    for name, key, fmt in rows:
        table.add_row(name, fmt.format(thr[key]), fmt.format(lat[key]))
    return table


Event = tuple[str, str]  # (service, HopTrace event)


def _stage(service: str, inputs: tuple[tuple[Event, str], ...], start: str, end: str, what: str,
           out: str) -> list[tuple[str, tuple[Event, ...], Event]]:
    """The rows of one stage on frame -> belief: a transport per (source event, input stream), decode
    + join (from the last arrival), its step (`start` → `end` marks), encode + put of `out`."""
    rows = [(f"transport {src[0]} → {service}", (src,), (service, f"recv:{inp}")) for src, inp in inputs]
    return rows + [
        (f"{service}: decode + join", tuple(r[2] for r in rows), (service, start)),
        (f"{service}: {what}", ((service, start),), (service, end)),
        (f"{service}: encode + put", ((service, end),), (service, f"put:{out}")),
    ]


def _hops() -> tuple[tuple[str, tuple[Event, ...], Event], ...]:
    """(row, from events, to event) along frame -> belief, in order: segmentation labels the frame
    while the eigenspace projects it (`early`: e0 / e1), bayes joins both (its decode + join row
    starts at the later of the two arrivals), then the belief goes back to the ingest. A row's time
    is to − max(from) per seq."""
    frame = (("ingest", "put:frame"), "frame")
    label = (("segmentation", "put:label"), "label")
    eigenframe = (("eigenspace", "put:eigenframe"), "eigenframe")
    return tuple(
        _stage("segmentation", (frame,), "p0", "p1", "process()", "label")
        + _stage("eigenspace", (frame,), "e0", "e1", "project (early)", "eigenframe")
        + _stage("bayes", (label, eigenframe), "p0", "p1", "process()", "belief")
        + [("transport bayes → ingest", (("bayes", "put:belief"),), ("ingest", "belief"))]
    )


HOPS = _hops()


def hop_breakdown(trace_dir: str, vehicle: str = "ugv1") -> list[tuple[str, float, float, int]]:
    """Per hop of `HOPS`: (row, p50 ms, p90 ms, frames) from the `HopTrace` files of one run (the
    first time each event was seen per seq), plus the end-to-end row ingest put → belief."""
    from pathlib import Path

    first: dict[tuple[str, str, int], float] = {}
    for path in sorted(Path(trace_dir).glob(f"{vehicle}-*.json")):
        service = path.name[len(vehicle) + 1 :].rsplit("-", 1)[0]
        for event, seq, t in json.loads(path.read_text()):
            first.setdefault((service, event, seq), t)
    seqs = sorted(seq for (service, event, seq) in first if (service, event) == ("ingest", "belief"))

    def row(name: str, src: tuple[Event, ...], b: Event) -> tuple[str, float, float, int]:
        ms = sorted(
            (first[(*b, s)] - max(first[(*a, s)] for a in src)) * 1e3
            for s in seqs if (*b, s) in first and all((*a, s) in first for a in src)
        )
        if not ms:
            return name, float("nan"), float("nan"), 0
        return name, ms[len(ms) // 2], ms[min(len(ms) - 1, int(0.9 * len(ms)))], len(ms)

    rows = [row(name, a, b) for name, a, b in HOPS]
    rows.append(row("end to end (ingest put → belief)", (("ingest", "put:frame"),), ("ingest", "belief")))
    return rows


def run_hops(recording: str, hz: float = 75.0, frames: int = 600, as_json: bool = False) -> list[Any]:
    """Where the frame → belief latency goes: a replay at `hz` with every service recording
    `HopTrace` timestamps (`HIERMAP_TRACE_DIR`), then p50 / p90 per hop (transport between two
    processes until the main loop takes the sample from its inbox, decode + the wait for the other
    parts, `process()`, encode + journal + put; segmentation and the eigenspace's projection run
    side by side, so the end to end is not the sum of the rows)."""
    import os
    import tempfile

    from rich.console import Console
    from rich.table import Table

    check_replay(recording, hz=hz, counts={"--frames": frames})
    with tempfile.TemporaryDirectory(prefix="hiermap-hops-") as trace_dir:
        os.environ["HIERMAP_TRACE_DIR"] = trace_dir  # the launcher passes it on to every child
        try:
            lat = distributed(recording, ["--hz", str(hz), "--limit", str(frames)])
        finally:
            del os.environ["HIERMAP_TRACE_DIR"]
        rows = hop_breakdown(trace_dir)
    if as_json:
        print(json.dumps({"latency": lat, "hops": rows}, indent=1))
        return rows
    table = Table(title=f"frame → belief latency by hop — {recording} at {hz:g} Hz (ms)")
    for col in ("hop", "p50", "p90", "frames"):
        table.add_column(col, justify="left" if col == "hop" else "right")
    for name, p50, p90, n in rows:
        table.add_row(name, f"{p50:.3f}", f"{p90:.3f}", str(n))
    Console().print(table)
    return rows


def fleet_load(
    recording: str, vehicles: list[str], limit: int | None = None, timeout_s: float = 900.0
) -> dict:
    """`hiermap bench fleet`: every vehicle replays `recording` at `--rate max` at once through its
    own stages on one router; per vehicle frames/s and lost frames (published by ingest but with no
    belief from bayes, after the replay's end and a settling deadline), plus the aggregate rate."""
    check_replay(recording, counts={"--limit": limit})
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


if __name__ == "__main__":  # python -m services.bench hops RECORDING [HZ] [FRAMES]
    if len(sys.argv) < 3 or sys.argv[1] != "hops":
        sys.exit("usage: python -m services.bench hops RECORDING [HZ] [FRAMES]")
    run_hops(
        sys.argv[2],
        hz=float(sys.argv[3]) if len(sys.argv) > 3 else 75.0,
        frames=int(sys.argv[4]) if len(sys.argv) > 4 else 600,
    )
