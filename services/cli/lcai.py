"""CLI of LCAI (thesis Chapter 4): `hiermap eval-lcai` and `hiermap bench lcai`."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import typer

from hiermap.errors import ConfigError, InputError

EVAL_HELP = """Loop closing with appearance information on a recording with ground truth and an image.

Reads the frames (gt_pose needed for scoring only) and the recording's UAV image (or renders one
from the gt-posed scans with --render-m-per-px, for real logs without an image), cuts the run into
submaps (hiermap.segmentation.Segmenter with --min-submap-m), builds the submap chain from odometry,
takes loop pairs from the recording's confirmed loop events or else from ground-truth revisits, and
runs every method on the same chain: odometry, mapping_only (gtsam pose graph), kummerle (pose graph
+ image registration priors), appearance_only (epsilon = 0), lcai_ga (GA only), lcai (GA + snake).
Prints RMS of the submap origins (eq 4.56) and seconds per method; writes all of it to --json and
the figures (configurations over the image, per-submap error) to --plots. --study adds the epsilon
study on blurred and coarser copies of the image (thesis §4.5.8).

Example:  hiermap eval-lcai recordings/jungle.mcap --json out/lcai_jungle.json --plots out/lcai_jungle
"""

BENCH_HELP = """Time LCAI: GVF vs image size (multigrid, direct and explicit solvers), the whole LCAI
on a synthetic 32-submap chain, and GA time vs population x generations x points (eq 4.54).

Example:  hiermap bench lcai --sizes 256,512,1024
"""


def _finite(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "item") and not isinstance(obj, (list, dict)):
        try:
            return _finite(obj.item())
        except (ValueError, AttributeError):
            return obj
    return obj


def _table(title: str, rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    if not rows:
        return
    t = Table(title=title)
    for k in rows[0]:
        t.add_column(k)
    for r in rows:
        t.add_row(*[f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()])
    Console().print(t)


def _loops_from_events(path: Path, labels: list, vehicle: str | None) -> Any:
    """Confirmed loop events of the recording -> (m, 2) submap pairs, or None when there are none."""
    import numpy as np

    from schemas.recording import read_messages

    seq_to_submap = {lb.seq: lb.submap_id for lb in labels}
    pairs = set()
    for key, _stamp, msg in read_messages(path, keys=["hiermap/*/loop"]):
        if vehicle is not None and f"/{vehicle}/" not in key:
            continue
        ev = msg.to_core()
        if ev.kind != "confirmed" or ev.matched_vehicle or ev.seq not in seq_to_submap:
            continue
        a, b = int(ev.matched_submap), int(seq_to_submap[ev.seq])
        if a >= 0 and b > a + 1:
            pairs.add((a, b))
    return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2) if pairs else None


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("eval-lcai", help=EVAL_HELP)
    def eval_lcai(
        recording: Path = typer.Argument(..., help="MCAP recording with frames (gt_pose) and an image."),
        json_out: Path | None = typer.Option(None, "--json", help="Write all results to this JSON file."),
        plots: Path | None = typer.Option(None, "--plots", help="Directory for the figures."),
        vehicle: str | None = typer.Option(None, "--vehicle", help="Vehicle (default: the only one)."),
        epsilon: float = typer.Option(1.0, "--epsilon", min=0.0, help="Weight ε of the mapping energy."),
        min_submap_m: float = typer.Option(
            40.0, "--min-submap-m", min=1.0, help="Shortest submap (m); the thesis has ≈60 m submaps."
        ),
        loops: str = typer.Option(
            "auto", "--loops", help="auto | events | truth: where loop pairs come from."
        ),
        render_m_per_px: float | None = typer.Option(
            None,
            "--render-m-per-px",
            help="Render the image from the gt-posed scans at this scale (real logs).",
        ),
        image_blur_px: float = typer.Option(0.0, "--image-blur-px", min=0.0, help="Degrade: blur the image."),
        image_offset_m: str | None = typer.Option(
            None, "--image-offset-m", help="Degrade: 'dx,dy' georef error."
        ),
        image_missing: str | None = typer.Option(
            None, "--image-missing", help="Degrade: blank rectangle 'x0,y0,x1,y1' as image fractions."
        ),
        study: bool = typer.Option(False, "--study", help="Also run the ε study on blurred/coarser images."),
        limit: int | None = typer.Option(None, "--limit", min=2, help="Only the first N frames."),
        seed: int = typer.Option(0, "--seed", help="GA seed."),
        population: int = typer.Option(150, "--population", min=4, help="GA population (thesis 150)."),
        generations: int = typer.Option(350, "--generations", min=1, help="GA generations (thesis 350)."),
        edge_method: str = typer.Option(
            "auto",
            "--edge-method",
            help="auto | canny | gradient | structure. structure = outline of the roadmap legend's "
            "building grey (the facades); auto = structure for a known legend (hiermap's OSM roadmaps), "
            "else gradient.",
        ),
        structure_gray: str | None = typer.Option(
            None, "--structure-gray", help="'low,high' grey band of the buildings (another roadmap's legend)."
        ),
        road_term: str = typer.Option(
            "auto", "--road-term", help="auto | on | off: the on-road likelihood of the vehicle's path."
        ),
        snake_iterations: int | None = typer.Option(
            None, "--snake-iterations", min=0, help="Most snake iterations (default 30; stops at balance)."
        ),
    ) -> None:
        from rich.progress import Progress

        from hiermap.lcai.config import LcaiConfig
        from hiermap.lcai.evaluation import evaluate, loop_pairs_from_ground_truth
        from hiermap.lcai.render import degrade, render_reference
        from hiermap.segmentation import SegmentationConfig, Segmenter
        from schemas.recording import read_frames, read_images

        if loops not in ("auto", "events", "truth"):
            raise ConfigError(f"--loops={loops!r}: use auto, events or truth")
        if edge_method not in ("auto", "canny", "gradient", "structure"):
            raise ConfigError(f"--edge-method={edge_method!r}: use auto, canny, gradient or structure")
        if road_term not in ("auto", "on", "off"):
            raise ConfigError(f"--road-term={road_term!r}: use auto, on or off")
        band = None
        if structure_gray is not None:
            try:
                band = tuple(float(v) for v in structure_gray.split(","))
            except ValueError:
                raise ConfigError(f"--structure-gray={structure_gray!r}: two numbers 'low,high'") from None
            if len(band) != 2:
                raise ConfigError(f"--structure-gray={structure_gray!r}: two numbers 'low,high'")
        with Progress(transient=True) as bar:
            task = bar.add_task("reading frames", total=None)
            frames = []
            for f in read_frames(recording, vehicle=vehicle):
                frames.append(f)
                if limit is not None and len(frames) >= limit:
                    break
            bar.update(task, description="segmenting")
            if not frames:
                raise InputError(f"{recording}: no frames")
            if frames[0].gt_pose is None:
                raise InputError(
                    f"{recording}: frames have no gt_pose; eval-lcai scores against ground truth"
                )
            seg = Segmenter(SegmentationConfig(min_submap_m=min_submap_m))
            labels = [seg.step(f) for f in frames]
            if render_m_per_px is not None:
                image = render_reference(frames, render_m_per_px)
            else:
                images = read_images(recording)
                if not images:
                    raise InputError(
                        f"{recording}: no image channel; pass --render-m-per-px to render one from "
                        f"the gt-posed scans"
                    )
                image = images[-1]
            if image_blur_px > 0 or image_offset_m or image_missing:
                try:
                    off = tuple(float(v) for v in image_offset_m.split(",")) if image_offset_m else (0.0, 0.0)
                    miss = tuple(float(v) for v in image_missing.split(",")) if image_missing else None
                except ValueError:
                    raise ConfigError(
                        "--image-offset-m 'dx,dy' / --image-missing 'x0,y0,x1,y1' must be numbers"
                    ) from None
                if len(off) != 2 or (miss is not None and len(miss) != 4):
                    raise ConfigError("--image-offset-m takes 2 numbers, --image-missing 4")
                image = degrade(image, blur_px=image_blur_px, offset_m=off, missing=miss)
            pairs = None
            source = "truth"
            if loops in ("auto", "events"):
                pairs = _loops_from_events(recording, labels, vehicle)
                source = "events"
                if pairs is None and loops == "events":
                    raise InputError(f"{recording}: no confirmed loop events; use --loops truth")
            if pairs is None:
                pairs = loop_pairs_from_ground_truth(frames, labels)
                source = "truth"
            bar.update(task, description=f"LCAI + peers on {labels[-1].submap_id + 1} submaps")
            cfg = LcaiConfig(
                epsilon=epsilon, seed=seed, population=population, generations=generations,
                edge_method=edge_method, structure_gray=band, road_term=road_term,
                **({} if snake_iterations is None else {"snake_iterations": snake_iterations}),
            )
            ev = evaluate(frames, labels, image, cfg, loops=pairs)
        rows = [
            {"method": k, "rms_m": r.rms_m, "rms_px": r.rms_m / image.m_per_px, "seconds": r.seconds}
            for k, r in ev.methods.items()
        ]
        _table(
            f"LCAI on {recording.name}: {ev.gt.shape[0]} submaps, {len(pairs)} loops ({source}), "
            f"image {image.pixels.shape[1]}x{image.pixels.shape[0]} @ {image.m_per_px:g} m/px",
            rows,
        )
        out = ev.to_json()
        out.update(
            {
                "recording": str(recording),
                "loop_source": source,
                "loops_requested": pairs.tolist(),
                "n_frames": len(frames),
                "min_submap_m": min_submap_m,
            }
        )
        if study:
            from hiermap.lcai.study import epsilon_study

            srows = epsilon_study(ev.config, ev.clouds, image, ev.gt, cfg=cfg)
            _table("ε study (thesis §4.5.8)", srows)
            out["epsilon_study"] = srows
        if plots is not None:
            from hiermap.lcai.plots import plot_configurations, plot_errors

            plots.mkdir(parents=True, exist_ok=True)
            p1 = plot_configurations(ev, plots / "lcai_configurations.png")
            p2 = plot_errors(ev, plots / "lcai_errors.png")
            typer.echo(f"plots: {p1} {p2}")
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(_finite(out), indent=1))
            typer.echo(f"wrote {json_out}")

    @bench.command("lcai", help=BENCH_HELP)
    def bench_lcai(
        sizes: str = typer.Option("128,256,512,1024", "--sizes", help="GVF image sizes (comma separated)."),
        growth: bool = typer.Option(True, "--growth/--no-growth", help="Also time GA growth (eq 4.54)."),
        json_out: Path | None = typer.Option(None, "--json", help="Write the rows to this JSON file."),
    ) -> None:
        from hiermap.lcai.bench import bench_ga_growth, bench_gvf, bench_whole

        try:
            ns = tuple(int(s) for s in sizes.split(","))
        except ValueError:
            raise ConfigError(f"--sizes={sizes!r}: comma-separated integers, e.g. 256,512") from None
        if any(n < 16 or n > 4096 for n in ns):
            raise ConfigError(f"--sizes={sizes!r}: each size must be within 16..4096")
        out: dict[str, Any] = {}
        out["gvf"] = bench_gvf(ns)
        _table("GVF field (μ = 0.2): wall and CPU seconds", out["gvf"])
        out["whole"] = [bench_whole()]
        _table(
            "Whole LCAI on a synthetic 32-submap chain (GA + GVF + snake)",
            [{"quantity": k, "value": v} for k, v in out["whole"][0].items()],
        )
        if growth:
            out["growth"] = bench_ga_growth()
            _table("GA time vs population × generations × points (eq 4.54)", out["growth"])
        if json_out is not None:
            json_out.write_text(json.dumps(_finite(out), indent=1))
