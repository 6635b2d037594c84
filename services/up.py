"""`hiermap up --replay REC`: the README's main job, end to end through separate processes.

Starts the router and, per vehicle, segmentation, eigenspace, bayes, verify, lcai and recorder (plus
the uav service when the recording holds an aerial image, and with `crossloc="ugv2:ugv1"` the
crossloc stage of ugv2 against ugv1's map), waits for their liveliness, starts the ingest (with
crossloc: the peers' replays first, to their end, then the relocalizing vehicles'), follows the
beliefs with a progress bar until the ingest reports the last frame acknowledged and the recorder
holds the last belief and the last verification, prints the summary, stops everything.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any

from hiermap.errors import InputError
from services.catalog import PIPELINE
from services.common import replay_info
from services.ingest import IngestSettings
from services.launcher import LaunchError, System, start_system
from services.observe import collect_status, status_table
from services.settings import NAME_HELP, is_key_chunk, load_settings


def record_path(record: str, vehicle: str, vehicles: list[str]) -> str:
    if len(vehicles) == 1 or vehicle == vehicles[0]:
        return record
    p = Path(record)
    return str(p.with_name(f"{p.stem}-{vehicle}{p.suffix}"))


def run_up(
    replay: str | None,
    vehicles: str,
    rate: str = "max",
    hz: float | None = None,
    record: str | None = None,
    listen: str = "auto",
    prefix: str = "hiermap",
    pipeline_config: str | None = None,
    limit: int | None = None,
    log_dir: str | None = None,
    timeout_s: float | None = None,
    window: int | None = None,
    crossloc: str | None = None,
) -> dict[str, dict[str, Any]]:
    from rich.console import Console

    console = Console(stderr=True)
    vs = [v.strip() for v in vehicles.split(",") if v.strip()]
    if not vs:
        raise InputError(f"--vehicles {vehicles!r}: give at least one name, e.g. ugv1,ugv2")
    bad = [v for v in vs if not is_key_chunk(v)]
    if bad:
        raise InputError(f"--vehicles: {bad[0]!r} is not a vehicle name ({NAME_HELP}), e.g. ugv1,ugv2")
    # the ingest's own checks of --rate, --hz, --limit, --window (and --prefix), before any process starts
    load_settings(IngestSettings, prefix=prefix, rate=rate, hz=hz, limit=limit, window=window)
    has_image = False
    if replay:
        info = replay_info(replay, "--replay")
        has_image = bool(info.get("has_image"))
        if timeout_s is None:
            timeout_s = replay_deadline_s(info, rate, hz, limit)
    if pipeline_config and not Path(pipeline_config).is_file():
        raise InputError(f"--pipeline-config {pipeline_config!r} does not exist")
    pairs = parse_crossloc(crossloc, vs)

    def extra(name: str, vehicle: str) -> list[str]:
        args: list[str] = []
        if pipeline_config and name in ("segmentation", "eigenspace", "bayes", "verify", "crossloc"):
            args += ["--pipeline-config", pipeline_config]
        if name == "recorder" and record:
            args += ["-o", record_path(record, vehicle, vs)]
        return args

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt  # SIGTERM (docker stop, systemd) stops the children like Ctrl-C does

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even when started with SIGINT ignored
    t_start = time.monotonic()
    with start_system(
        vs, prefix=prefix, listen=listen, log_dir=log_dir, services=PIPELINE, extra=extra
    ) as system:
        if has_image:
            system.start_uav(str(replay))
        for v, peer in pairs:
            system.start_service("crossloc", v, ["--peer", peer, *extra("crossloc", v)])
        system.observer.wait_alive({f"{v}/crossloc" for v, _ in pairs}, 120.0, system.group.check)
        console.print(f"router {system.endpoint}; services up in {time.monotonic() - t_start:.1f} s")
        console.print(status_table(collect_status(system.session, prefix, 1.0)))
        if not replay:
            console.print("no --replay: serving until Ctrl-C")
            while True:
                system.group.check()
                time.sleep(0.5)  # idle supervision loop of a long-running deployment
        t_replay = time.monotonic()
        relocalizing = {v for v, _ in pairs}
        for wave in ([v for v in vs if v not in relocalizing], [v for v in vs if v in relocalizing]):
            for v in wave:  # the peers map first: a relocalizing vehicle sees their whole map
                stages = [*PIPELINE, "crossloc"] if v in relocalizing else list(PIPELINE)
                args = ["--replay", str(replay), "--rate", rate, "--wait-for", ",".join(stages)]
                if hz:
                    args += ["--hz", str(hz)]
                if limit:
                    args += ["--limit", str(limit)]
                if window:
                    args += ["--window", str(window)]
                system.start_service("ingest", v, args)
            if wave:
                follow(system, wave, timeout_s or 600.0, console)
        elapsed = time.monotonic() - t_replay
        summary = summarise(system, vs, elapsed)
        status = collect_status(system.session, prefix, 2.0) if pairs else {}
        for v, peer in pairs:
            diag = status.get(f"{v}/crossloc", {}).get("diag")
            summary[v][f"cross_loops_{peer}"] = diag.counters.get("cross_loops_confirmed", 0) if diag else 0
        print_summary(summary, console, record, vs)
        for v, peer in pairs:
            console.print(f"{v} in {peer}'s map: {summary[v][f'cross_loops_{peer}']} cross loops confirmed "
                          f"(`hiermap fleet-map` while running shows them)")
    return summary


def parse_crossloc(spec: str | None, vehicles: list[str]) -> list[tuple[str, str]]:
    """`"ugv2:ugv1[,ugv3:ugv1]"` -> [(vehicle, peer), ...]; both must be among `vehicles`."""
    pairs = []
    for item in filter(None, (x.strip() for x in (spec or "").split(","))):
        v, sep, peer = item.partition(":")
        if not sep or v not in vehicles or peer not in vehicles or v == peer:
            raise InputError(f"--crossloc {item!r}: give VEHICLE:PEER, two different vehicles of --vehicles "
                             f"{','.join(vehicles)} (e.g. --vehicles ugv1,ugv2 --crossloc ugv2:ugv1)")
        pairs.append((v, peer))
    return pairs


def replay_deadline_s(info: dict[str, Any], rate: str, hz: float | None, limit: int | None) -> float:
    """Default deadline of a replay: its paced duration (stamps / rate, or frames / hz) plus 10 min."""
    frames = min(int(info.get("frames") or 0), limit or 10**12)
    if hz:
        paced = frames / hz
    elif rate != "max":
        paced = (
            float(info.get("duration_s") or 0.0) * frames / max(1, int(info.get("frames") or 1)) / float(rate)
        )
    else:
        paced = 0.0
    return paced + 600.0


STALL_S = 60.0  # after the replay: nothing journaled and no verification for this long is an error


def follow(system: System, vehicles: list[str], timeout_s: float, console: Any) -> None:
    """Wait (progress bars) until every ingest is done, then until every recorder holds the last
    belief and, when verify runs, the last verification: verify trails the beliefs (off the hot
    path; ~100 frames/s on Intel), so its bar goes on after the replay, for as long as it advances."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    obs = system.observer
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as bar:
        tasks = {v: bar.add_task(f"{v} beliefs", total=None) for v in vehicles}

        def done() -> bool:
            for v in vehicles:
                total = obs.counter(f"{v}/ingest", "frames")
                if total > 0:
                    bar.update(tasks[v], total=total, completed=min(total, obs.belief_seq.get(v, -1) + 1))
            return all(obs.counter(f"{v}/ingest", "done", 0) == 1 for v in vehicles)

        obs.wait_for(done, timeout_s, "the end of the replay (ingest done)", system.group.check)
        waits = []
        for v in vehicles:
            last = obs.counter(f"{v}/ingest", "last_frame_seq")
            verify = obs.counter(f"{v}/verify", "verify_enabled", 0) == 1
            waits += [(v, suffix, last) for suffix in (("belief", "verify") if verify else ("belief",))]
            if verify:
                tasks[f"{v}/verify"] = bar.add_task(f"{v} verifications", total=last + 1)
        wait_journaled(system, waits, lambda v, n: bar.update(tasks[f"{v}/verify"], completed=n))


def wait_journaled(system: System, waits: list[tuple[str, str, int]], shown: Any, stall_s: float = STALL_S
                   ) -> None:
    """Until the recorder of each (vehicle, suffix, seq) of `waits` journaled that suffix up to seq;
    `shown(vehicle, n)` gets the verifications published so far. A LaunchError when neither a
    verification nor a journaled item came for `stall_s` (not a total deadline: a long recording's
    verify tail takes as long as it takes)."""
    obs = system.observer
    pending = list(waits)
    moved, t_moved = None, time.monotonic()
    while pending:
        system.group.check()
        published = {v: obs.verify_seq.get(v, -1) for v, _s, _l in waits}
        for v, suffix, last in list(pending):
            newest = obs.belief_seq.get(v, -1) if suffix == "belief" else published[v]
            if newest >= last:  # the stage published it: ask the recorder
                b = obs.history_last(v, suffix)
                if b is not None and b.seq >= last:
                    pending.remove((v, suffix, last))
        for v, suffix, last in waits:
            if suffix == "verify":
                shown(v, min(last + 1, published[v] + 1))
        now, state = time.monotonic(), (published, len(pending))
        if state != moved:
            moved, t_moved = state, now
        elif now - t_moved > stall_s:
            v, suffix, last = pending[0]
            raise LaunchError(f"{v}: the recorder did not journal the {suffix} of seq {last}, and nothing "
                              f"moved for {stall_s:g} s (logs: the recorder's and verify's, --log-dir)")
        with obs.cond:
            obs.cond.wait(0.1)


def summarise(system: System, vehicles: list[str], elapsed_s: float) -> dict[str, dict[str, Any]]:
    status = collect_status(system.session, system.prefix, 2.0)
    out: dict[str, dict[str, Any]] = {}
    for v in vehicles:

        def c(service: str, key: str, default: int = 0, v: str = v) -> int:
            d = status.get(f"{v}/{service}", {}).get("diag")
            return default if d is None else int(d.counters.get(key, default))

        label = system.observer.latest(f"{system.prefix}/{v}/label")
        ingest = status.get(f"{v}/ingest", {}).get("diag")
        frames = c("ingest", "frames")
        out[v] = {
            "frames": frames,
            "beliefs": c("bayes", "processed"),
            "submaps": 0 if label is None else label.submap_id + 1,
            "nodes": 0 if label is None else label.node_id + 1,
            "loops_opened": c("bayes", "loops_opened"),
            "loops_confirmed": c("bayes", "loops_confirmed"),
            "loops_rejected": c("bayes", "loops_rejected"),
            "relocalized_frames": c("bayes", "relocalized"),
            "verifications": c("verify", "published_verification"),
            "verified_frames": c("verify", "verified"),
            "rejected_frames": c("segmentation", "skipped")
            + sum(
                (status.get(f"{v}/segmentation", {}).get("diag").rejected.values())
                if status.get(f"{v}/segmentation", {}).get("diag")
                else []
            ),
            "elapsed_s": round(elapsed_s, 3),
            "replay_s": c("ingest", "replay_ms") / 1e3,
            "frames_per_s": round(frames * 1e3 / c("ingest", "replay_ms"), 1)
            if c("ingest", "replay_ms") > 0
            else 0.0,
            "cpu_s": {
                k.split("/", 1)[1]: round(e["diag"].counters.get("cpu_ms", 0) / 1e3, 2)
                for k, e in status.items()
                if k.startswith(f"{v}/") and e.get("diag") is not None
            },
            "latency_p50_ms": round(ingest.latency_p50_ms, 3) if ingest else None,
            "latency_p99_ms": round(ingest.latency_p99_ms, 3) if ingest else None,
        }
    return out


def print_summary(
    summary: dict[str, dict[str, Any]], console: Any, record: str | None, vehicles: list[str]
) -> None:
    from rich.table import Table

    caption = ("frames/s, p50, p99: frame published → belief received (at --rate max they include the "
               "wait in the credit window; the 75 Hz figures: hiermap bench pipeline)")
    table = Table(title="hiermap up: summary", caption=caption)
    cols = {
        "frames": "frames",
        "submaps": "submaps",
        "nodes": "nodes",
        "loops_confirmed": "loops confirmed",
        "loops_opened": "opened",
        "loops_rejected": "rejected",
        "relocalized_frames": "relocalized",
        "verified_frames": "verified",
        "frames_per_s": "frames/s",
        "latency_p50_ms": "p50 ms",
        "latency_p99_ms": "p99 ms",
    }
    table.add_column("vehicle")
    for title in cols.values():
        table.add_column(title, justify="right")
    for v, s in summary.items():
        table.add_row(v, *[f"{s[c]:.1f}" if isinstance(s[c], float) else str(s[c]) for c in cols])
    console.print(table)
    for v, s in summary.items():
        console.print(
            f"{v}: {s['frames']} frames, {s['submaps']} submaps, {s['nodes']} nodes; loop closures found: "
            f"{s['loops_confirmed']} confirmed ({s['loops_opened']} opened, {s['loops_rejected']} rejected); "
            f"{s['relocalized_frames']} relocalized frames ({s['verified_frames']} checked by verify); "
            f"{s['frames_per_s']} frames/s"
        )
        if record:
            console.print(f"{v}: recorded {record_path(record, v, vehicles)}")
