"""CLI of the offline runner and the evaluation: `hiermap run`, `hiermap eval`, `hiermap ablate`."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import typer

from hiermap.errors import InputError

RUN_HELP = (
    "Run the method offline over a recording and record every output into a new MCAP.\n\n"
    "Reads the frames, runs HierMapper frame by frame and writes OUT with the input frames, labels, "
    "eigenframes, eigen models (on rebuild), beliefs, loop events (the same typed channels the "
    "distributed recorder writes), a diag message with the per-frame latency, a Foxglove topological "
    "graph (/<vehicle>/graph) and the effective config in the metadata.\n\n"
    "Example:  hiermap run recordings/intel.mcap -o out/intel_run.mcap --set eigenspace.n_components=20"
)

EVAL_HELP = (
    "Score our recorded outputs and every peer method on the same frames (method.md §7).\n\n"
    "Reads OUT (from `hiermap run`), builds the ground-truth revisits from the reference poses "
    "(candidates > --exclusion-m of travel back, within --radius metres and 1 rad), runs the peers "
    "(scan_context, histogram, hist_icp, eigen_nn, seqslam) and prints recall at 100 % precision, "
    "F1max, PR-AUC and ms/frame per method and radius, at node level (frame level in the JSON). When the "
    "run verified the filter's claims (verify.enabled, the default) `hiermap` is the verified method and "
    "`hiermap_unverified` the filter alone.\n\n"
    "Example:  hiermap eval out/intel_run.mcap --json out/intel.json --plots out/intel_plots "
    "--radius 3 --radius 5"
)

ABLATE_HELP = (
    "Ablation of the method on one recording: λ, observation model, alignment, segmentation.\n\n"
    "Runs the pipeline in memory once per variant (dotted PipelineConfig overrides, see "
    "hiermap.eval.ablation.DEFAULT_VARIANTS) and scores ours only. Prints a table (markdown with "
    "--markdown) and writes all scores to --json.\n\n"
    "Example:  hiermap ablate recordings/intel.mcap --json out/ablation_intel.json --markdown"
)


TABLE_HELP = (
    "Markdown tables (all methods x radii) from several `hiermap eval --json` files.\n\n"
    "One row per file (named by the file stem), one column per method; a cell is R@100%P / F1max / "
    "PR-AUC at node level, frame level in brackets; then a ms/frame table.\n\n"
    "Example:  hiermap eval-table out/intel.json out/aces.json > table.md"
)

METHOD_ORDER = ("hiermap", "hiermap_unverified", "scan_context", "histogram", "hist_icp", "eigen_nn",
                "seqslam")


def results_markdown(docs: dict[str, dict]) -> str:
    """Markdown tables of eval result documents {name: doc} (see docs/evaluation.md)."""
    keys = {k for d in docs.values() for k in d if k.startswith("radius_")}
    radii = sorted(keys, key=lambda k: float(k[7:]))
    methods = [m for m in METHOD_ORDER if any(m in d.get(r, {}) for d in docs.values() for r in radii)]
    out: list[str] = []
    for r in radii:
        out += [f"**r = {float(r[7:]):g} m**: R@100%P / F1max / PR-AUC at node level (frame level)", ""]
        out.append("| log | frames | revisits | " + " | ".join(methods) + " |")
        out.append("|" + " --- |" * (len(methods) + 3))
        for name, d in docs.items():
            block = d.get(r)
            if not block:
                continue
            cells = []
            for m in methods:
                sc = block.get(m)
                if sc is None:
                    cells.append("–")
                    continue
                fl = sc["frame_level"]
                cells.append(f"{_fmt(sc['recall_at_100p'], 2)} / **{_fmt(sc['f1_max'], 2)}** / "
                             f"{_fmt(sc['pr_auc'], 2)} ({_fmt(fl['recall_at_100p'], 2)} / "
                             f"{_fmt(fl['f1_max'], 2)} / {_fmt(fl['pr_auc'], 2)})")
            n_rev = next(iter(block.values()))["n_revisits"]
            out.append(f"| {name} | {d.get('n_frames', '–')} | {n_rev} | " + " | ".join(cells) + " |")
        out.append("")
    out += ["**ms/frame**", "", "| log | " + " | ".join(methods) + " |", "|" + " --- |" * (len(methods) + 1)]
    for name, d in docs.items():
        block = d.get(radii[0], {}) if radii else {}
        ms = [_fmt(block.get(m, {}).get("ms_per_frame"), 1) for m in methods]
        out.append(f"| {name} | " + " | ".join(ms) + " |")
    return "\n".join(out) + "\n"


def _finite(obj: Any) -> Any:
    """JSON-safe copy: NaN/inf -> None."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _fmt(x: Any, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


BENCH_VERIFY_HELP = (
    "Cost per frame of the geometric verification stage (hiermap.verify) on recordings.\n\n"
    "Runs segmentation, eigenspace and filter once, then times Verifier.step alone on every frame "
    "(wall clock and CPU time; on a shared machine CPU time is the stable figure). Prints median and "
    "p99 ms/frame per recording.\n\n"
    "Example:  OPENBLAS_NUM_THREADS=1 hiermap bench verify recordings/intel.mcap recordings/jungle.mcap\n\n"
    "With --drift (recordings optional): a table of the cost of the heading-drift model "
    "(hiermap.verify.drift) against travel on seeded synthetic runs (a street grid, a burst of loop "
    "measurements every 50-200 m; hiermap.verify.drift_bench): CPU ms per update (add a measurement, "
    "refactorise, solve) and per predicted pair (new knots; the same pairs again, cached), sparse vs "
    "the former dense solver (dense only up to --drift-dense-max-km: its matrix needs 32·K² bytes, "
    "K knots).\n\n"
    "Example:  OPENBLAS_NUM_THREADS=1 hiermap bench verify --drift --drift-km 1 --drift-km 10 --drift-km 100"
)


def _drift_table(kms: list[float], dense_max_km: float, world: str, seed: int, console: Any) -> Any:
    """The `bench verify --drift` table (see BENCH_VERIFY_HELP)."""
    from rich.table import Table

    from hiermap.verify.drift import HeadingDrift
    from hiermap.verify.drift_bench import drift_costs, synthetic_loops

    if world not in ("grid", "random"):
        raise InputError(f"--drift-world={world!r}: use grid or random")
    if any(not (km > 0) for km in kms):
        raise InputError(f"--drift-km {kms}: every travel must be > 0 km")
    table = Table(title=f"hiermap bench verify --drift: HeadingDrift cost against travel ({world} world, "
                        f"seed {seed}; CPU ms, medians)")
    for c in ("travel km", "knots", "loop meas.", "solver", "update ms", "predict ms", "predict cached ms",
              "nnz H", "nnz factor"):
        table.add_column(c, justify="right")
    for km in kms:
        with console.status(f"drift model, {km:g} km"):
            loops = synthetic_loops(1e3 * km, seed, world=world)
            if len(loops) <= 10:
                raise InputError(f"--drift-km {km:g}: only {len(loops)} loop measurements; use a longer "
                                 "travel")
            for solver in ("sparse", "dense"):
                if solver == "dense" and km > dense_max_km:
                    n = 2 * int(1e3 * km / HeadingDrift().knot_m)  # unknowns of the bench's model
                    table.add_row(f"{km:g}", "", "", "dense", f"– ({8 * n * n / 1e9:.1f} GB)", "–", "–", "",
                                  "")
                    continue
                c = drift_costs(loops, solver, seed=seed)
                table.add_row(f"{km:g}", str(c.n_knots), str(c.n_measurements), solver,
                              f"{c.update_ms:.2f}", f"{c.predict_ms:.3f}", f"{c.predict_cached_ms:.3f}",
                              str(c.nnz_info),
                              str(c.nnz_factor) if c.nnz_factor else "")
    return table


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("verify", help=BENCH_VERIFY_HELP)
    def bench_verify(
        recordings: list[Path] = typer.Argument(None, help="MCAP recordings with frames."),
        sets: list[str] = typer.Option([], "--set", help="PipelineConfig override, dotted key=value."),
        limit: int | None = typer.Option(None, "--limit", min=1, help="Only the first N frames."),
        drift: bool = typer.Option(False, "--drift", help="Also time the drift model against travel."),
        drift_km: list[float] = typer.Option([1.0, 10.0, 100.0], "--drift-km", help="Synthetic travel, km "
                                             "(repeatable)."),
        drift_dense_max_km: float = typer.Option(10.0, "--drift-dense-max-km", help="Time the dense solver "
                                                 "only up to this travel, km."),
        drift_world: str = typer.Option("grid", "--drift-world", help="grid (revisits of places) | random "
                                        "(loops to uniformly random earlier travel: the sparse worst case)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the synthetic runs."),
    ) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn
        from rich.table import Table

        from hiermap.verify.bench import verify_costs
        from schemas.recording import read_frames
        from services.offline import load_config

        recordings = recordings or []
        if not recordings and not drift:
            raise InputError("bench verify: give recordings to time Verifier.step, or --drift (or both)")
        cfg = load_config(None, sets)
        console = Console()
        if drift:
            console.print(_drift_table(drift_km, drift_dense_max_km, drift_world, seed, console))
        if not recordings:
            return
        table = Table(title="hiermap bench verify: Verifier.step per frame (ms)")
        for c in ("recording", "frames", "verified", "beams", "cpu median", "cpu p99", "cpu mean",
                  "wall median", "wall p99"):
            table.add_column(c, justify="left" if c == "recording" else "right")
        for rec in recordings:
            frames = list(read_frames(rec))[:limit]
            if not frames:
                raise InputError(f"{rec}: no frames to benchmark")
            with Progress(TextColumn(rec.name), BarColumn(), TaskProgressColumn(), console=console,
                          transient=True) as bar:
                task = bar.add_task("verify", total=1)
                cost = verify_costs(frames, cfg, progress=lambda i, n, b=bar, t=task: b.update(
                    t, completed=i, total=n))
            table.add_row(rec.name, str(cost.n_frames), str(cost.n_verified), str(frames[0].n_beams),
                          f"{cost.cpu_median_ms:.2f}", f"{cost.cpu_p99_ms:.2f}", f"{cost.cpu_mean_ms:.2f}",
                          f"{cost.wall_median_ms:.2f}", f"{cost.wall_p99_ms:.2f}")
        console.print(table)

    @app.command("run", help=RUN_HELP)
    def run_cmd(
        recording: Path = typer.Argument(..., help="Input MCAP recording with frames."),
        output: Path = typer.Option(..., "--output", "-o", help="MCAP file to write."),
        config: str | None = typer.Option(None, "--config", help="PipelineConfig file (JSON or YAML)."),
        sets: list[str] = typer.Option([], "--set", help="Override, dotted key=value (repeatable)."),
        vehicle: str | None = typer.Option(None, "--vehicle", help="Vehicle to run (default: the only one)."),
        limit: int | None = typer.Option(None, "--limit", min=1, help="Only the first N frames."),
        scene_every: int = typer.Option(100, "--scene-every", min=1, help="Frames between graph updates."),
    ) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        from services.offline import load_config, run_offline

        cfg = load_config(config, sets)
        with Progress(TextColumn("[bold]hiermap run"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("frames"), TimeRemainingColumn(), transient=False) as bar:
            task = bar.add_task("run", total=None)

            def tick(i: int, n: int) -> None:
                bar.update(task, completed=i, total=n)

            summary = run_offline(recording, output, cfg, vehicle=vehicle, scene_every=scene_every,
                                  limit=limit, on_frame=tick)
        Console().print(
            f"{summary.frames} frames ({summary.rejected} rejected), {summary.submaps} submaps, "
            f"{summary.nodes} nodes, loop events {summary.loop_events}, "
            f"{summary.ms_per_frame:.2f} ms/frame -> {summary.output}"
        )

    @app.command("eval", help=EVAL_HELP)
    def eval_cmd(
        recording: Path = typer.Argument(..., help="Output MCAP of `hiermap run` (or a recorder)."),
        json_out: Path | None = typer.Option(None, "--json", help="Write all scores + config here."),
        plots: Path | None = typer.Option(None, "--plots", help="Directory for the PNG figures."),
        radius: list[float] = typer.Option([3.0, 5.0], "--radius", help="Revisit radius, m (repeatable)."),
        peer: list[str] = typer.Option([], "--peer", help="Only these peers (repeatable; default all)."),
        no_peers: bool = typer.Option(False, "--no-peers", help="Score ours only."),
        exclusion_m: float = typer.Option(10.0, "--exclusion-m", help="Candidates need more travel back, m."),
        score: str = typer.Option("confidence", "--score", help="Our confidence: confidence | prob."),
        vehicle: str | None = typer.Option(None, "--vehicle", help="Vehicle to evaluate."),
    ) -> None:
        from rich.console import Console
        from rich.table import Table

        from hiermap.eval.suite import evaluate
        from hiermap.peers import PEER_NAMES
        from services.offline import read_run

        if any(not (r > 0 and math.isfinite(r)) for r in radius):
            raise InputError(f"--radius: every radius must be a positive number of metres, got {radius}")
        console = Console()
        run = read_run(recording, vehicle=vehicle)
        peers = () if no_peers else tuple(peer) if peer else PEER_NAMES
        with console.status("evaluating") as status:
            ev = evaluate(run, radii=radius, peers=peers, exclusion_m=exclusion_m, score=score,
                          on_progress=lambda p: status.update(f"running peer {p}"))
        for key, block in ev.results.items():
            table = Table(title=f"{recording.name} — {key.replace('_', ' ')} m, node level (frame level)")
            for col in ("method", "R@100%P", "F1max", "PR-AUC", "revisits", "loc err (nodes/m)", "ms/frame"):
                table.add_column(col, justify="left" if col == "method" else "right")
            for m, s in block.items():
                f = s["frame_level"]
                table.add_row(
                    m,
                    f"{_fmt(s['recall_at_100p'])} ({_fmt(f['recall_at_100p'])})",
                    f"{_fmt(s['f1_max'])} ({_fmt(f['f1_max'])})",
                    f"{_fmt(s['pr_auc'])} ({_fmt(f['pr_auc'])})",
                    str(s["n_revisits"]),
                    f"{_fmt(s['loc_err_nodes_median'], 1)} / {_fmt(s['loc_err_m_median'], 2)}",
                    _fmt(s["ms_per_frame"], 2),
                )
            console.print(table)
        if json_out is not None:
            doc = {
                "recording": str(recording),
                "n_frames": len(run.frames),
                "protocol": {"radii_m": list(radius), "heading_tol_rad": 1.0, "exclusion_m": exclusion_m,
                             "our_score": score, "peers": list(peers), "headline_level": "node"},
                "config": json.loads(run.pipeline_cfg.model_dump_json()) if run.pipeline_cfg else None,
                **ev.results,
            }
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(_finite(doc), indent=1))
            console.print(f"scores -> {json_out}")
        if plots is not None:
            from hiermap.eval.plots import plot_posterior, plot_pr_curves, plot_trajectory

            plots.mkdir(parents=True, exist_ok=True)
            curves = {r: {lvl: {m: s.curve for m, s in d.items()} for lvl, d in lv.items()}
                      for r, lv in ev.scores.items()}
            name = recording.stem
            made = [plot_pr_curves(curves, plots / "pr_curves.png", title=name)]
            r0 = min(ev.gt)
            thr = ev.scores[r0]["node"]["hiermap"].curve.f1_max_threshold
            made.append(plot_trajectory(ev.gt[r0], ev.matches["node"]["hiermap"], ev.nodes,
                                        plots / "trajectory_loops.png", threshold=thr,
                                        title=f"{name}: our loop closures at r = {r0:g} m, F1max operating "
                                              f"point (confidence >= {thr:.3g})"))
            made.append(plot_posterior(run.beliefs, ev.gt[r0], ev.nodes, plots / "posterior.png",
                                       title=f"{name}: posterior over nodes (top-k)"))
            console.print("plots -> " + ", ".join(str(p) for p in made))

    @app.command("eval-table", help=TABLE_HELP)
    def table_cmd(
        results: list[Path] = typer.Argument(..., help="JSON files written by `hiermap eval --json`."),
    ) -> None:
        docs = {}
        for p in results:
            try:
                docs[p.stem] = json.loads(p.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise InputError(f"{p}: not a readable `hiermap eval --json` result ({exc})") from None
            if not any(k.startswith("radius_") for k in docs[p.stem]):
                raise InputError(f"{p}: has no radius_* blocks; write it with `hiermap eval ... --json {p}`")
        typer.echo(results_markdown(docs), nl=False)

    @app.command("ablate", help=ABLATE_HELP)
    def ablate_cmd(
        recording: Path = typer.Argument(..., help="Input MCAP recording with frames and ground truth."),
        json_out: Path | None = typer.Option(None, "--json", help="Write every variant's scores here."),
        config: str | None = typer.Option(None, "--config", help="Base PipelineConfig (JSON or YAML)."),
        sets: list[str] = typer.Option([], "--set", help="Base override, dotted key=value (repeatable)."),
        variant: list[str] = typer.Option([], "--variant", help="Only these variants (repeatable)."),
        radius: list[float] = typer.Option([3.0, 5.0], "--radius", help="Revisit radius, m (repeatable)."),
        limit: int | None = typer.Option(None, "--limit", min=1, help="Only the first N frames."),
        markdown: bool = typer.Option(False, "--markdown", help="Print the table as markdown."),
    ) -> None:
        from rich.console import Console
        from rich.table import Table

        from hiermap.eval.ablation import DEFAULT_VARIANTS, run_ablation
        from schemas.recording import read_frames
        from services.offline import load_config

        unknown = [v for v in variant if v not in DEFAULT_VARIANTS]
        if unknown:
            choices = ", ".join(DEFAULT_VARIANTS)
            raise InputError(f"--variant {unknown[0]!r} is unknown; choose from {choices}")
        variants = {k: DEFAULT_VARIANTS[k] for k in variant} if variant else DEFAULT_VARIANTS
        cfg = load_config(config, sets)
        frames = list(read_frames(recording))[:limit]
        console = Console()
        with console.status("ablation") as status:
            rows = run_ablation(frames, cfg, variants, radii=radius,
                                on_variant=lambda v: status.update(f"variant {v}"))
        keys = [f"radius_{float(r):.1f}" for r in radius]
        header = ["variant"] + [f"{m} r={float(r):g}" for r in radius for m in ("R@100%P", "F1max", "PR-AUC")]
        header += ["submaps", "ms/frame"]
        lines = []
        for name, row in rows.items():
            if "error" in row:
                lines.append([name] + ["error"] * (3 * len(keys)) + ["–", "–"])
                continue
            cells = [name]
            for k in keys:
                cells += [_fmt(row[k]["recall_at_100p"]), _fmt(row[k]["f1_max"]), _fmt(row[k]["pr_auc"])]
            cells += [str(row["submaps"]), _fmt(row["ms_per_frame"], 1)]
            lines.append(cells)
        if markdown:
            print("| " + " | ".join(header) + " |")
            print("|" + " --- |" * len(header))
            for cells in lines:
                print("| " + " | ".join(cells) + " |")
        else:
            table = Table(title=f"ablation on {recording.name} (ours, node level)")
            for h in header:
                table.add_column(h)
            for cells in lines:
                table.add_row(*cells)
            console.print(table)
        for name, row in rows.items():
            if "error" in row:
                console.print(f"[red]{name}: {row['error']}")
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            doc = {"recording": str(recording), "base_config": json.loads(cfg.model_dump_json()),
                   "variants": rows}
            json_out.write_text(json.dumps(_finite(doc), indent=1))
            console.print(f"scores -> {json_out}")
