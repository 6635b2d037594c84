"""Commands of the distributed service: router, service, up, query, status, bench pipeline."""

from __future__ import annotations

from pathlib import Path

import typer

CONNECT_HELP = "Router endpoint to connect to (client mode); env HIERMAP_CONNECT."


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("router")
    def router(
        listen: str = typer.Option("tcp/127.0.0.1:7447", help="Endpoint to listen on."),
        config: Path | None = typer.Option(
            None, "--config", help="Zenoh JSON5 config (mode is forced to router)."
        ),
        sets: list[str] = typer.Option(
            [], "--set", help="One zenoh config setting KEY=JSON over the file and the defaults (repeatable)."
        ),
    ) -> None:
        """Run the embedded Zenoh router (a Python process in mode "router"; no zenohd needed).

        Example: hiermap router --listen tcp/127.0.0.1:7447
        With a zenoh setting: hiermap router --set transport/link/tx/threads=4
        """
        from services.router import run_router
        from services.session import parse_overrides

        run_router(listen, config, overrides=parse_overrides(sets, "--set"))

    @app.command("service")
    def service(
        name: str = typer.Argument(
            ..., help="ingest | segmentation | eigenspace | bayes | verify | lcai | recorder | uav | crossloc"
        ),
        vehicle: str | None = typer.Option(None, help="Vehicle name (env HIERMAP_VEHICLE, default ugv1)."),
        prefix: str | None = typer.Option(None, help="Key prefix (env HIERMAP_PREFIX, default hiermap)."),
        connect: str | None = typer.Option(None, help=CONNECT_HELP),
        zenoh_config: str | None = typer.Option(None, help="Zenoh JSON5 config file (else $ZENOH_CONFIG)."),
        pipeline_config: str | None = typer.Option(None, help="PipelineConfig YAML/JSON for the stages."),
        replay: str | None = typer.Option(None, help="[ingest] MCAP recording to replay."),
        sim: str | None = typer.Option(None, help="[ingest] 'jungle': simulate the run live instead."),
        rate: str | None = typer.Option(None, help="[ingest] 'max' or a real-time factor."),
        hz: float | None = typer.Option(None, help="[ingest] fixed frame rate instead of stamps."),
        window: int | None = typer.Option(None, help="[ingest] frames in flight beyond the newest belief."),
        limit: int | None = typer.Option(None, help="[ingest] replay only the first N frames."),
        wait_for: str | None = typer.Option(None, help="[ingest] services to await (comma-separated)."),
        output: str | None = typer.Option(None, "--output", "-o", help="[recorder] MCAP file to write."),
        recording: str | None = typer.Option(None, help="[uav] MCAP with a GeoImage."),
        image: str | None = typer.Option(None, help="[uav] PNG/JPEG image file."),
        origin_x: float | None = typer.Option(None, help="[uav] world x of the top-left pixel (m)."),
        origin_y: float | None = typer.Option(None, help="[uav] world y of the top-left pixel (m)."),
        m_per_px: float | None = typer.Option(None, help="[uav] metres per pixel."),
        peer: str | None = typer.Option(None, help="[crossloc] vehicle whose published map to use."),
        crossloc_config: str | None = typer.Option(None, help="[crossloc] CrossLocConfig YAML/JSON."),
    ) -> None:
        """Run one stage as its own process until SIGINT/SIGTERM.

        Every service declares liveliness <prefix>/<vehicle>/alive/<name>, publishes diag counters on
        <prefix>/<vehicle>/diag and catches up from history when (re)started.

        Example: hiermap service ingest --replay recordings/aces.mcap --rate max --connect tcp/127.0.0.1:7447
        """
        from services.catalog import run_service

        specific = {
            "replay": replay,
            "rate": rate,
            "hz": hz,
            "window": window,
            "limit": limit,
            "wait_for": wait_for,
            "output": output,
            "recording": recording,
            "image": image,
            "origin_x": origin_x,
            "origin_y": origin_y,
            "m_per_px": m_per_px,
            "peer": peer,
            "crossloc_config": crossloc_config,
        }
        run_service(
            name,
            vehicle=vehicle,
            prefix=prefix,
            connect=connect,
            zenoh_config=zenoh_config,
            pipeline_config=pipeline_config,
            **specific,
        )

    @app.command("up")
    def up(
        replay: str | None = typer.Option(None, help="Recording to replay through the services."),
        vehicles: str = typer.Option("ugv1", help="Comma-separated vehicles (one set of stages each)."),
        rate: str = typer.Option("max", help="'max' (flow-controlled) or a real-time factor."),
        hz: float | None = typer.Option(None, help="Fixed replay frame rate instead of stamps."),
        record: str | None = typer.Option(None, help="Write what the recorder journaled to this MCAP."),
        listen: str = typer.Option("auto", help="Router endpoint; 'auto' = a free loopback port."),
        prefix: str = typer.Option("hiermap", help="Key prefix."),
        pipeline_config: str | None = typer.Option(None, help="PipelineConfig YAML/JSON for the stages."),
        limit: int | None = typer.Option(None, help="Replay only the first N frames."),
        log_dir: str | None = typer.Option(None, help="Directory for the processes' logs (default: temp)."),
        timeout: float | None = typer.Option(
            None, help="Deadline of the replay, seconds (default: its paced duration + 600)."
        ),
        crossloc: str | None = typer.Option(
            None, help="VEHICLE:PEER[,...]: relocalize VEHICLE in PEER's map (crossloc stage); the peers "
            "replay first."
        ),
    ) -> None:
        """Start the router and every service as separate processes, replay, summarise, stop.

        Waits for each service's liveliness, replays the recording (flow-controlled at --rate max),
        waits until the last frame's belief is out and journaled, prints a summary (frames, submaps,
        nodes, loop closures, relocalized frames) and stops everything (SIGINT, then SIGKILL).

        Example: hiermap up --replay recordings/aces.mcap --record out.mcap
        Two vehicles, UGV 2 relocalized in UGV 1's map:
        hiermap up --replay recordings/fleet.mcap --vehicles ugv1,ugv2 --crossloc ugv2:ugv1
        """
        from services.up import run_up

        run_up(
            replay=replay,
            vehicles=vehicles,
            rate=rate,
            hz=hz,
            record=record,
            listen=listen,
            prefix=prefix,
            pipeline_config=pipeline_config,
            limit=limit,
            log_dir=log_dir,
            timeout_s=timeout,
            crossloc=crossloc,
        )

    query = typer.Typer(help="Ask the running services (queryables).", no_args_is_help=True)
    app.add_typer(query, name="query")

    @query.command("node")
    def query_node(
        vehicle: str = typer.Option("ugv1", help="Vehicle to ask."),
        prefix: str = typer.Option("hiermap", help="Key prefix."),
        connect: str = typer.Option("tcp/127.0.0.1:7447", help=CONNECT_HELP),
        timeout: float = typer.Option(5.0, help="Seconds to wait for the bayes service."),
    ) -> None:
        """Where is the vehicle now: node, submap, probability, seq, relocalized or new territory.

        Example: hiermap query node --vehicle ugv1 --connect tcp/127.0.0.1:7447
        """
        from services.observe import query_node as run

        r = run(vehicle=vehicle, prefix=prefix, connect=connect, timeout_s=timeout)
        where = "relocalized (mapped place)" if r.relocalized else "new territory (T^0, building this node)"
        typer.echo(f"{vehicle}: node {r.node_id} submap {r.submap_id} p={r.prob:.3f} seq {r.seq} — {where}")
        if r.verified_seq >= 0:  # the verify stage's newest check (it trails the belief)
            what = f"node {r.verified_node_id}" if r.verified_node_id >= 0 else "nothing to verify"
            typer.echo(f"{vehicle}: verified at seq {r.verified_seq}: {what}, score {r.verified_score:.3f}")

    @query.command("history")
    def query_history(
        key: str = typer.Option(
            "belief", help="Key or suffix journaled by the recorder (belief, label, loop, ...)."
        ),
        first: int | None = typer.Option(None, "--from", help="First seq (inclusive)."),
        last_seq: int | None = typer.Option(None, "--to", help="Last seq (inclusive)."),
        last: int | None = typer.Option(None, help="Only the N newest seqs."),
        vehicle: str = typer.Option("ugv1", help="Vehicle whose recorder to ask."),
        prefix: str = typer.Option("hiermap", help="Key prefix."),
        connect: str = typer.Option("tcp/127.0.0.1:7447", help=CONNECT_HELP),
    ) -> None:
        """Journaled messages of one key in a seq range, from the recorder (one line each, JSON).

        Example: hiermap query history --key loop --from 0 --to 500
        """
        import json

        from services.observe import history
        from services.session import open_session, zenoh_config

        with open_session(zenoh_config(connect=connect)) as session:
            msgs = history(session, f"{prefix}/{vehicle}/query/history", key, first, last_seq, last)
        for msg in msgs:
            typer.echo(json.dumps({"schema": type(msg).SCHEMA_ID, **msg.model_dump(mode="json")}))
        if not msgs:
            from services.observe import NotAvailable

            raise NotAvailable(f"no {key!r} messages in that range (is the recorder of {vehicle} running?)")

    @app.command("status")
    def status(
        prefix: str = typer.Option("hiermap", help="Key prefix."),
        connect: str = typer.Option("tcp/127.0.0.1:7447", help=CONNECT_HELP),
        timeout: float = typer.Option(2.0, help="Seconds to wait for replies."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Liveliness of every service of every vehicle, with its latest diag counters.

        Example: hiermap status --connect tcp/127.0.0.1:7447
        """
        from services.observe import print_status

        print_status(prefix=prefix, connect=connect, timeout_s=timeout, as_json=as_json)

    @bench.command("pipeline")
    def bench_pipeline(
        recording: str = typer.Argument("recordings/intel.mcap", help="Recording to push through."),
        hz: float = typer.Option(75.0, help="Frame rate of the latency run."),
        latency_frames: int = typer.Option(600, help="Frames of the latency run."),
        limit: int | None = typer.Option(None, help="Frames of the throughput run (default: all)."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Throughput (--rate max) and end-to-end latency (ingest publish → belief, at --hz) through
        the processes, beside the offline runner on the same recording; prints a table with ratios.

        Example: hiermap bench pipeline recordings/intel.mcap
        """
        from services.bench import run_bench

        run_bench(recording, hz=hz, latency_frames=latency_frames, limit=limit, as_json=as_json)

    @bench.command("hops")
    def bench_hops(
        recording: str = typer.Argument("recordings/intel.mcap", help="Recording to replay."),
        hz: float = typer.Option(75.0, help="Replay rate (frames/s)."),
        frames: int = typer.Option(600, min=1, help="Frames to replay."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Where the frame → belief latency goes: replays at --hz with every service keeping hop
        timestamps (HIERMAP_TRACE_DIR), then prints p50 / p90 per hop — transport between two
        processes until the main loop takes the sample, decode + the wait for the other parts,
        the stage's step, encode + put — and the end to end. Segmentation and the eigenspace's
        projection run side by side, so the end to end is the longer branch plus bayes.

        Example: hiermap bench hops recordings/intel.mcap --hz 75 --frames 600
        """
        from services.bench import run_hops

        run_hops(recording, hz=hz, frames=frames, as_json=as_json)

    @bench.command("transport")
    def bench_transport(
        subscribers: int = typer.Option(3, help="Subscriber processes (FIFO channels, as the stages)."),
        samples: int = typer.Option(8, help="Samples put at once (BLOCK, reliable)."),
        size_bytes: int = typer.Option(67_000, help="Bytes per sample (a 64-frame Intel batch: ~67 kB)."),
        repeat: int = typer.Option(4, help="Bursts, each through a fresh router."),
        quiet_s: float = typer.Option(1.0, help="Quiet time before each burst, s."),
        router_set: list[str] | None = typer.Option(
            None, help="Zenoh config override of the router, KEY=JSON (repeatable)."
        ),
        every_set: list[str] | None = typer.Option(
            None, "--set", help="Zenoh config override of every session, router and clients, KEY=JSON "
            "(repeatable)."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Zenoh alone: how long a burst takes through the router, as at the start of a --rate max
        replay. Runs the project's router, SUBSCRIBERS processes and one client that puts SAMPLES at
        once after QUIET_S of quiet; prints put → recv of the first and last sample per burst.

        Example: hiermap bench transport --subscribers 3 --samples 8 --size-bytes 67000
        With a router setting: hiermap bench transport --router-set transport/link/tx/threads=4
        With zenoh's shared memory (off in the project's sessions): hiermap bench transport --set
        transport/shared_memory/enabled=true
        """
        from services.bench_transport import run_transport

        run_transport(subscribers, samples, size_bytes, repeat, quiet_s, router_set, as_json, every_set)

    @bench.command("fleet")
    def bench_fleet(
        recording: str = typer.Argument("recordings/intel.mcap", help="Recording every vehicle replays."),
        vehicles: str = typer.Option("ugv1,ugv2", help="Comma-separated vehicle names (one pipeline each)."),
        limit: int | None = typer.Option(None, help="Frames per vehicle (default: all)."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Load test: several UGVs replay at --rate max at the same time through one router, each
        with its own stages; prints frames/s per vehicle and in all, and lost frames (published by
        ingest without a belief from bayes), which must be 0.

        Example: hiermap bench fleet recordings/intel.mcap --vehicles ugv1,ugv2
        """
        from hiermap.errors import InputError
        from services.bench import fleet_load, print_fleet_load

        names = [v.strip() for v in vehicles.split(",") if v.strip()]
        if not names:
            raise InputError(f"--vehicles {vehicles!r}: give at least one name, e.g. ugv1,ugv2")
        result = fleet_load(recording, names, limit)
        print_fleet_load(result, as_json)
        if result["lost"]:
            raise typer.Exit(1)
