"""CLI of fleet collaboration: `hiermap eval-fleet`, `hiermap crossloc`, `hiermap fleet-map`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from hiermap.errors import ConfigError, InputError

EVAL_HELP = """Cross-vehicle relocalization on a two-vehicle recording (method.md §7 adapted).

Runs the map vehicle (default ugv1) through the offline pipeline to build its map, then the query
vehicle's (ugv2) frames through hiermap.fleet.CrossVehicleLocalizer against that map (--timing final:
the map vehicle's final model; live: its labels and models as published up to each query stamp;
each claim verified by ICP against the map vehicle's scans unless the config says
{"verify": {"enabled": false}}), and scores with ground truth in the shared world frame: a query
frame is a revisit when some map frame lies within r m and 1 rad; a claim is right when the named
map node holds such a frame. Prints recall at 100 % precision, F1max and PR-AUC at each radius for
ours and the single-scan peer (nearest map frame in the map's eigenspace), writes everything to
--json and PR curves to --plots.

Example:  hiermap sim -o fleet.mcap --vehicles 2 --length-m 600 && hiermap eval-fleet fleet.mcap --json f.json
"""

CROSSLOC_HELP = """Run the cross-vehicle relocalization stage of VEHICLE against PEER's published map.

Subscribes to PEER's frame (its scans: each cross claim is verified by ICP against them), label and
eigen/model (history fetched first: late-joiner safe) and to VEHICLE's frame and label (joined on
seq); publishes cross loop events (confirmed only after a registration) on VEHICLE's loop key with
matched_vehicle=PEER and the cross belief on <prefix>/VEHICLE/cross/PEER/belief. Liveliness
<prefix>/VEHICLE/alive/crossloc, diag on <prefix>/VEHICLE/diag.

Example:  hiermap crossloc --vehicle ugv2 --peer ugv1 --connect tcp/127.0.0.1:7447
"""

MAP_HELP = """The merged fleet map from the running services: every vehicle's current node (query/node),
its cross belief against each peer (cross/*/belief) and its submap configuration (query/map),
merged into one table (the union of the vehicles' submap configurations; --json writes it). The
map is in one common frame (the UAV image's) once every vehicle's lcai registered its chain.

With expectations (--vehicles, --cross, --common-frame, --done) and --wait S it asks again until all
hold (exit 0) or S seconds passed (exit 2 naming what is unmet): the fleet scenario's check.

Examples:  hiermap fleet-map --connect tcp/127.0.0.1:7447 --json merged.json

  hiermap fleet-map --vehicles ugv1,ugv2 --cross ugv2:ugv1 --common-frame --done --wait 300
"""


def _load_model(path: Path | None, cls: Any) -> Any:
    if path is None:
        return cls()
    if not path.is_file():
        raise ConfigError(f"--config {path}: no such file")
    text = path.read_text()
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            return cls.model_validate(yaml.safe_load(text) or {})
        return cls.model_validate_json(text)
    except Exception as exc:
        raise ConfigError(f"--config {path}: {exc}") from None


def _table(title: str, rows: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title)
    for k in rows[0]:
        t.add_column(k)
    for r in rows:
        t.add_row(*(f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()))
    Console().print(t)


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("eval-fleet", help=EVAL_HELP)
    def eval_fleet(
        recording: Path = typer.Argument(..., help="MCAP with two vehicles' frames (gt_pose needed)."),
        json_out: Path | None = typer.Option(None, "--json", help="Write all results to this JSON file."),
        plots: Path | None = typer.Option(None, "--plots", help="Directory for the PR-curve figure."),
        map_vehicle: str = typer.Option("ugv1", "--map-vehicle", help="Vehicle whose map is used."),
        query_vehicle: str = typer.Option("ugv2", "--query-vehicle", help="Vehicle that relocalizes."),
        timing: str = typer.Option("final", "--timing", help="final | live: which map state the query sees."),
        config: Path | None = typer.Option(None, "--config", help="CrossLocConfig JSON/YAML."),
        pipeline_config: str | None = typer.Option(None, "--pipeline-config", help="PipelineConfig file."),
        radii: str = typer.Option("3,5", "--radii", help="Comma-separated radii r (m)."),
        merged: bool = typer.Option(False, "--merged", help="Also register both vehicles to the "
                                    "recording's image (LCAI) and score the merged map."),
    ) -> None:
        from rich.progress import Progress

        from hiermap.fleet import CrossLocConfig
        from hiermap.fleet.evaluation import TIMINGS, evaluate_fleet
        from hiermap.pipeline import run_batch
        from schemas.recording import read_frames
        from services.common import load_pipeline_config

        if timing not in TIMINGS:
            raise ConfigError(f"--timing={timing!r}: use one of {', '.join(TIMINGS)}")
        try:
            radii_m = tuple(float(v) for v in radii.split(","))
        except ValueError:
            raise ConfigError(f"--radii={radii!r}: give numbers, e.g. 3,5") from None
        cfg = _load_model(config, CrossLocConfig)
        pc = load_pipeline_config(pipeline_config)
        with Progress(transient=True) as bar:
            task = bar.add_task("reading frames", total=None)
            fa = list(read_frames(recording, vehicle=map_vehicle))
            fb = list(read_frames(recording, vehicle=query_vehicle))
            for v, fr in ((map_vehicle, fa), (query_vehicle, fb)):
                if not fr:
                    raise InputError(f"{recording}: no frames of {v!r} (a two-vehicle recording has "
                                     "hiermap/<v>/frame channels; `hiermap info` lists them)")
            bar.update(task, description=f"{map_vehicle}: building its map ({len(fa)} frames)")
            out_a = run_batch(fa, pc)
            bar.update(task, description=f"{query_vehicle}: segmenting its run ({len(fb)} frames)")
            out_b = run_batch(fb, pc)
            bar.update(task, description="cross-vehicle relocalization + peer")
            res = evaluate_fleet(fa, fb, map_vehicle, cfg, pc, radii_m, timing, out_a, out_b)
            if merged:
                from hiermap.fleet.merged import register_fleet
                from schemas.recording import read_images

                images = read_images(recording)
                if not images:
                    raise InputError(f"{recording}: no image channel; --merged registers to the UAV image")
                bar.update(task, description="LCAI: both vehicles to the image")
                res["merged_map"] = register_fleet({map_vehicle: fa, query_vehicle: fb}, images[-1])
        res.update(recording=str(recording), map_vehicle=map_vehicle, query_vehicle=query_vehicle,
                   config=json.loads(cfg.model_dump_json()))
        rows = []
        for r, block in res["radii"].items():
            for name in ("ours", "eigen_nn_node", "eigen_nn_frame"):
                s = block[name]
                rows.append({"r (m)": r, "method": name, "recall@100p": s["recall_at_100p"],
                             "F1max": s["f1_max"], "PR-AUC": s["pr_auc"], "revisits": block["n_revisits"]})
        ev = res["events"]
        _table(f"{query_vehicle} against {map_vehicle}'s map ({timing}): {res['n_query_frames']} query "
               f"frames, {res['n_map_nodes']} map nodes; events opened {ev['opened']} confirmed "
               f"{ev['confirmed']} rejected {ev['rejected']}", rows)
        if merged:
            mm = res["merged_map"]
            cols = ("n_submaps", "rms_odometry_m", "rms_lcai_m", "seconds")
            _table(f"merged map in the image frame: RMS of {mm['merged']['n_submaps']} submap origins, fleet "
                   f"odometry {mm['rms_fleet_odometry_m']:.2f} m -> LCAI {mm['rms_fleet_lcai_m']:.2f} m",
                   [{"vehicle": v, **{k: x[k] for k in cols}} for v, x in mm["vehicles"].items()])
        if plots is not None:
            from hiermap.fleet.plots import plot_fleet_pr

            plots.mkdir(parents=True, exist_ok=True)
            typer.echo(f"plots: {plot_fleet_pr(res, plots / 'fleet_pr.png')}")
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(res, indent=1, default=float))
            typer.echo(f"wrote {json_out}")

    @app.command("crossloc", help=CROSSLOC_HELP)
    def crossloc(
        vehicle: str | None = typer.Option(None, help="This vehicle (env HIERMAP_VEHICLE, default ugv1)."),
        peer: str | None = typer.Option(None, help="Vehicle whose map to relocalize in (env HIERMAP_PEER)."),
        prefix: str | None = typer.Option(None, help="Key prefix (env HIERMAP_PREFIX, default hiermap)."),
        connect: str | None = typer.Option(None, help="Router endpoint (client mode); env HIERMAP_CONNECT."),
        zenoh_config: str | None = typer.Option(None, help="Zenoh JSON5 config file (else $ZENOH_CONFIG)."),
        pipeline_config: str | None = typer.Option(None, help="PipelineConfig YAML/JSON (preprocessing)."),
        crossloc_config: str | None = typer.Option(None, help="CrossLocConfig YAML/JSON."),
    ) -> None:
        from services.catalog import run_service

        run_service(
            "crossloc", vehicle=vehicle, peer=peer, prefix=prefix, connect=connect, zenoh_config=zenoh_config,
            pipeline_config=pipeline_config, crossloc_config=crossloc_config,
        )

    @app.command("fleet-map", help=MAP_HELP)
    def fleet_map(
        prefix: str = typer.Option("hiermap", help="Key prefix."),
        connect: str | None = typer.Option(
            None, help="Router endpoint (client mode); default: $ZENOH_CONFIG's, else tcp/127.0.0.1:7447."
        ),
        timeout: float = typer.Option(5.0, help="Seconds to wait for the replies."),
        json_out: Path | None = typer.Option(None, "--json", help="Write the merged map to this JSON file."),
        vehicles: str = typer.Option("", "--vehicles", help="Expect these vehicles (comma list) to answer "
                                     "`hiermap query node` and query/map."),
        cross: list[str] = typer.Option([], "--cross", help="Expect V:PEER, a confirmed cross loop of V "
                                        "naming a submap of PEER's map (repeatable)."),
        common_frame: bool = typer.Option(False, "--common-frame", help="Expect maps in the image frame."),
        done: bool = typer.Option(False, "--done", help="Expect every replay done and node (and, with "
                                  "--common-frame, map) at its last frame."),
        wait: float = typer.Option(0.0, "--wait", min=0, help="Ask again until the expectations hold, "
                                   "at most this many seconds."),
    ) -> None:
        from schemas.keys import check_name
        from services.crossloc import FleetExpectation, wait_fleet_map
        from services.observe import NotAvailable

        pairs = []
        for item in cross:
            v, sep, peer = item.partition(":")
            if not sep or not v or not peer or v == peer:
                raise ConfigError(f"--cross {item!r}: give VEHICLE:PEER of two vehicles, e.g. ugv2:ugv1")
            pairs.append((check_name(v), check_name(peer)))
        names = tuple(check_name(v.strip()) for v in vehicles.split(",") if v.strip())
        expect = FleetExpectation(names, tuple(pairs), common_frame, done)
        merged, missing = wait_fleet_map(prefix, connect, expect, wait, timeout)
        merged["unmet"] = missing
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(merged, indent=1))
            typer.echo(f"wrote {json_out}")
        if not merged["vehicles"]:
            raise NotAvailable(f"no vehicle answered under {prefix!r} (are the services running?)")
        rows = []
        for v, info in sorted(merged["vehicles"].items()):
            node = info.get("node") or {}
            peers = "; ".join(
                f"{p}: node {c['node_id']} (p={c['prob']:.2f})" if c["relocalized"] else f"{p}: —"
                for p, c in sorted(info.get("cross", {}).items()))
            rows.append({"vehicle": v, "node": node.get("node_id", "—"), "submap": node.get("submap_id", "—"),
                         "seq": node.get("seq", "—"), "submaps": info.get("n_submaps", 0),
                         "frame": info.get("frame", "—"), "map seq": info.get("map_seq", "—"),
                         "in peer map": peers or "—"})
        _table(f"fleet map: {merged['n_submaps']} submaps of {len(merged['vehicles'])} vehicles, "
               f"{len(merged['cross_loops'])} cross loops, common frame: {merged['common_frame']}", rows)
        if missing:
            raise NotAvailable(f"fleet-map: after {wait:g} s still unmet: " + "; ".join(missing))
        if names or pairs or common_frame or done:
            typer.echo("fleet-map: every expectation met")
