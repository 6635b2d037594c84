"""`hiermap import …`: real robot logs → MCAP recordings (importer in `hiermap.importers`)."""

from __future__ import annotations

from pathlib import Path

import typer

RADISH_ATTRIBUTION = (
    "Radish: The Robotics Data Set Repository (http://radish.sourceforge.net/), corrected logs as "
    "redistributed by acschaefer/ple (data/carmen)."
)
# Contributors named in the Freiburg SLAM-benchmark listing (datasets/radish_corrected_carmen/SOURCES.md).
RADISH_CONTRIBUTORS = {
    "intel": "Intel Research Lab Seattle, Dirk Hähnel",
    "aces": "ACES building, UT Austin, Patrick Beeson",
    "csail": "MIT CSAIL, Cyrill Stachniss",
    "fr079": "University of Freiburg building 079, Cyrill Stachniss",
}


def _contributor(log_name: str) -> str:
    stem = log_name.split("-corrected")[0].split(".")[0]
    return RADISH_CONTRIBUTORS.get(stem, "see the Radish entry of this dataset for its contributors")


def _sha256(path: Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def register(app: typer.Typer, bench: typer.Typer) -> None:
    import_app = typer.Typer(
        help="Import real robot logs into MCAP recordings (the input of `hiermap run` and `hiermap up`).",
        no_args_is_help=True,
    )
    app.add_typer(import_app, name="import")

    @import_app.command("carmen")
    def carmen(
        log: Path = typer.Argument(..., help="CARMEN log, plain or gzipped (e.g. intel-corrected.log.gz)."),
        output: Path = typer.Option(..., "--output", "-o", help="MCAP recording to write."),
        vehicle: str = typer.Option("ugv1", help="Vehicle name stored with every frame."),
        synth_odometry: bool = typer.Option(
            False, "--synth-odometry",
            help="Replace the log's odometry by seeded noisy copies of the corrected increments "
            "(for logs without usable ODOM lines, e.g. Radish orebro).",
        ),
        seed: int = typer.Option(0, help="Seed of --synth-odometry noise."),
        skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip and count malformed lines."),
        limit: int | None = typer.Option(None, min=1, help="Import only the first N scans."),
        max_range: float | None = typer.Option(None, min=0.1, help="Override the log's max range (m)."),
        laser: str = typer.Option("front", help="'front' (FLASER/ROBOTLASER1) or 'rear'."),
    ) -> None:
        """Convert a CARMEN log into a recording of frames (scan + raw odometry + reference pose).

        Radish "corrected" logs are detected automatically: their corrected poses become the
        ground truth and the raw odometry is rebuilt from the ODOM chain (docs/importers.md).

        Example:

          hiermap import carmen radish_corrected_carmen/intel-corrected.log.gz -o intel.mcap

          hiermap import carmen orebro-corrected.log.gz -o orebro.mcap --synth-odometry --seed 1
        """
        import numpy as np
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn

        from hiermap.importers import read_carmen
        from schemas.recording import RecordingWriter

        console = Console(stderr=True)
        with Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                      console=console, transient=True) as progress:
            task = progress.add_task(f"reading {log.name}", total=None)
            imported = read_carmen(
                log, synth_odometry=synth_odometry, seed=seed, skip_bad=skip_bad, limit=limit,
                laser=laser, max_range_m=max_range,
                on_progress=lambda done, total: progress.update(task, completed=done, total=total),
            )
            metadata = {
                "source_file": log.name,
                "source_sha256": _sha256(log),
                "importer": "hiermap.importers.carmen.read_carmen",
                "importer_options": imported.config.model_dump_json(),
                "layout": imported.layout,
                "odometry_source": imported.odometry_source,
                "stamps_source": imported.stamps_source,
                "max_range_m": repr(imported.max_range_m),
                "max_range_source": imported.max_range_source,
                "skipped_lines": str(len(imported.skipped)),
                "attribution": f"{RADISH_ATTRIBUTION} Contributor: {_contributor(log.name)}."
                if imported.layout == "radish-corrected" else f"CARMEN log {log.name}",
            }
            write = progress.add_task(f"writing {output.name}", total=len(imported.frames))
            output.parent.mkdir(parents=True, exist_ok=True)
            with RecordingWriter(output, vehicle=vehicle, metadata=metadata) as writer:
                for frame in imported.frames:
                    writer.write_frame(frame)
                    progress.advance(write)

        frames = imported.frames
        if imported.has_ground_truth:
            xy = np.array([f.gt_pose[:2] for f in frames])
            length_m, length_of = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0, "gt"
        else:
            length_m = float(sum(np.hypot(f.odom_delta[0], f.odom_delta[1]) for f in frames))
            length_of = "odometry"
        typer.echo(
            f"{output}: {len(frames)} frames x {imported.n_beams} beams, "
            f"{length_m:.1f} m travelled ({length_of}), "
            f"ground truth: {'yes' if imported.has_ground_truth else 'no'}; layout {imported.layout}, "
            f"odometry {imported.odometry_source}, stamps {imported.stamps_source}, "
            f"max range {imported.max_range_m:g} m, {len(imported.skipped)} bad lines skipped"
        )
