"""`hiermap bench core`: cost of the method core (implementation in `hiermap.benchmarks.core`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import typer


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("core")
    def bench_core(
        submaps: int = typer.Option(500, min=1, help="Submaps in the map while timing the steps."),
        beams: int = typer.Option(361, min=8, help="Beams per scan."),
        components: int = typer.Option(40, min=1, help="λ, eigenvectors kept."),
        measure: int = typer.Option(2000, min=10, help="Frames timed after the warm-up."),
        stored: str = typer.Option("1000,10000,100000", help="Stored-frame counts for the rebuild timing."),
        memory_frames: int = typer.Option(100_000, min=0, help="Frames of the peak-memory run (0: skip)."),
        quick: bool = typer.Option(False, help="Small sizes for a smoke run (30 submaps, 0.5k/1k frames)."),
        json_out: Path | None = typer.Option(None, "--json", help="Also write the figures as JSON."),
    ) -> None:
        """Per-stage step cost (median, p99), rebuild time against stored frames, peak memory.

        Seeded synthetic 361-beam frames; rebuild frames are excluded from the step figures. On a
        shared machine pin BLAS to one thread for stable numbers, e.g.

          OPENBLAS_NUM_THREADS=1 hiermap bench core

          hiermap bench core --quick
        """
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn
        from rich.table import Table

        from hiermap.benchmarks.core import peak_memory, rebuild_times, step_costs
        from hiermap.errors import ConfigError

        try:
            counts = tuple(int(v) for v in stored.split(","))
        except ValueError:
            raise ConfigError(f"--stored: {stored!r} is not a comma list of frame counts, e.g. 1000,10000") \
                from None
        small = [n for n in counts if n < 10]
        if small:  # fewer frames give fewer than the 5 rebuilds whose median is reported
            raise ConfigError(f"--stored: {small[0]} stored frames is too few to time a rebuild; give >= 10 "
                              "per count, e.g. 1000,10000")
        if quick:
            submaps, measure, counts, memory_frames = 30, 200, (500, 1000), min(memory_frames, 2000)
        console = Console()
        cols = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), TimeElapsedColumn())
        with Progress(*cols, console=console, transient=True) as bar:
            task = bar.add_task("step costs", total=1)

            def prog(i: int, n: int) -> None:
                bar.update(task, completed=i, total=n)

            costs = step_costs(beams, components, submaps, n_measure=measure, progress=prog)
            bar.update(task, description="rebuilds")
            rebuilds = rebuild_times(counts, submaps, beams, components, progress=prog)
            rebuilds_sums = rebuild_times(counts, submaps, beams, components, progress=prog,
                                          exemplar_spacing_m=None)
            mem = None
            if memory_frames:
                bar.update(task, description="peak memory")
                mem = peak_memory(memory_frames, n_beams=beams, progress=prog)
        t = Table(title=f"hiermap bench core, CPU time ({beams} beams, λ={components}, {submaps} submaps; "
                        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')})")
        for c in ("stage", "median ms", "p99 ms", "frames"):
            t.add_column(c, justify="right" if c != "stage" else "left")
        for c in costs:
            t.add_row(c.name, f"{c.median_ms:.3f}", f"{c.p99_ms:.3f}", str(c.n))
        console.print(t)
        r = Table(title="eigenspace rebuild vs stored frames (median of the last 5)")
        for c in ("stored frames", "submaps", "rebuild ms (default)", "rebuild ms (no exemplars)"):
            r.add_column(c, justify="right")
        for (n, ns, ms), (_, _, ms0) in zip(rebuilds, rebuilds_sums, strict=True):
            r.add_row(str(n), str(ns), f"{ms:.1f}", f"{ms0:.1f}")
        console.print(r)
        if mem is not None:
            per = mem[2] / memory_frames * 1e3
            console.print(f"HierMapper over {memory_frames} frames: peak traced {mem[0]:.0f} MB, "
                          f"max RSS {mem[1]:.0f} MB, {mem[2]:.1f} s ({per:.2f} ms/frame incl. rebuilds)")
        if json_out is not None:
            out = {"step": [c.__dict__ for c in costs],
                   "rebuild": [{"stored": n, "submaps": ns, "ms": ms, "ms_no_exemplars": ms0}
                               for (n, ns, ms), (_, _, ms0) in zip(rebuilds, rebuilds_sums, strict=True)],
                   "memory": None if mem is None else {"frames": memory_frames, "peak_traced_mb": mem[0],
                                                       "max_rss_mb": mem[1], "seconds": mem[2]}}
            json_out.write_text(json.dumps(out, indent=2))
