"""`hiermap info REC` (what a recording holds) and `hiermap bench codec` (wire codec speed/size)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("info")
    def info(
        recording: Path = typer.Argument(..., help="MCAP recording (e.g. recordings/jungle.mcap)."),
        as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON instead of tables."),
    ) -> None:
        """Show what a recording holds: channels with message counts and schemas, frames, beams,
        duration, vehicles, whether ground truth and UAV images are present, and its metadata.

        Example: hiermap info recordings/jungle.mcap --json | jq .frames
        """
        from schemas.recording import recording_info

        summary = recording_info(recording)
        if as_json:
            typer.echo(json.dumps(summary, indent=2, sort_keys=True))
            return
        _print_info(summary)

    @app.command("recover")
    def recover(
        damaged: Path = typer.Argument(..., help="Truncated or corrupt MCAP recording."),
        output: Path = typer.Option(..., "--output", "-o", help="Where to write the recovered recording."),
        as_json: bool = typer.Option(False, "--json", help="Print the counts as JSON."),
    ) -> None:
        """Salvage a damaged recording (e.g. of a process killed while writing): copy every chunk that
        still reads and passes its CRC, up to the truncation point, dropping messages that no longer
        decode, into a new valid file with a 'hiermap.recovery' metadata record.

        Example: hiermap recover crashed.mcap -o fixed.mcap && hiermap info fixed.mcap
        """
        from schemas.recording import recover_recording

        result = recover_recording(damaged, output)
        if as_json:
            typer.echo(json.dumps(result, indent=2, sort_keys=True))
            return
        typer.echo(
            f"{output}: kept {result['messages_kept']:,} messages on {result['channels']} channels, dropped "
            f"{result['messages_dropped']:,}, skipped {result['chunks_skipped']} corrupt chunks"
            + (f"; the source stops early ({result['stopped_at']})" if result["truncated"] else "")
        )

    @bench.command("codec")
    def bench_codec(
        beams: int = typer.Option(361, min=1, max=8192, help="Beams per frame."),
        number: int = typer.Option(5000, min=10, help="Messages per timing run."),
        repeat: int = typer.Option(5, min=1, help="Timing runs; the best is reported."),
        cold: int = typer.Option(
            100, min=0, help="Also time this many cold decodes, each after a --gap-ms sleep (0: skip)."
        ),
        gap_ms: float = typer.Option(13.3, min=0.0, help="Sleep before each cold decode (13.3 = 75 Hz)."),
    ) -> None:
        """Encode+decode time and size of one laser frame: hiermap-codec/1 vs pydantic JSON of the same
        fields as lists (model_dump_json / model_validate_json). Prints a table with ratios, then the
        decode time with cold caches (one decode after each --gap-ms sleep, as a stage decodes a
        frame at 75 Hz), which on a shared VM is many times the hot figure.

        Example: hiermap bench codec --beams 361
        """
        from rich.table import Table

        from schemas.bench import run

        rows = run(beams=beams, number=number, repeat=repeat)
        ours, base = rows
        table = Table(title=f"{beams}-beam frame, CPU time per message, best of {repeat} x {number}")
        for col in ("format", "encode µs", "decode µs", "decodes/s", "round trip µs", "bytes", "bit-exact"):
            table.add_column(col, justify="left" if col == "format" else "right")
        for r in rows:
            table.add_row(
                r.name,
                f"{r.encode_us:.1f}",
                f"{r.decode_us:.1f}",
                f"{r.decodes_per_s:,.0f}",
                f"{r.roundtrip_us:.1f}",
                f"{r.bytes:,}",
                "yes" if r.exact else "no",
            )
        table.add_row(
            "ratio JSON / codec",
            f"{base.encode_us / ours.encode_us:.2f}x",
            f"{base.decode_us / ours.decode_us:.2f}x",
            "",
            f"{base.roundtrip_us / ours.roundtrip_us:.2f}x",
            f"{base.bytes / ours.bytes:.2f}x",
            "",
        )
        _console().print(table)
        if cold:
            from schemas.bench import run_cold

            c = run_cold(beams=beams, number=cold, gap_ms=gap_ms)
            title = f"decode with cold caches: median of {cold}, each after a {gap_ms:g} ms sleep"
            cold_table = Table(title=title)
            for col in ("format", "cold decode µs", "cold / hot"):
                cold_table.add_column(col, justify="left" if col == "format" else "right")
            for r, key in ((ours, "codec_us"), (base, "json_us")):
                cold_table.add_row(r.name, f"{c[key]:.1f}", f"{c[key] / r.decode_us:.1f}x")
            _console().print(cold_table)


def _print_info(summary: dict) -> None:
    from rich.table import Table

    console = _console()
    table = Table(title=summary["path"])
    for col in ("topic", "schema", "encoding", "messages"):
        table.add_column(col, justify="right" if col == "messages" else "left")
    for topic, ch in summary["channels"].items():
        table.add_row(topic, ch["schema"], ch["encoding"], f"{ch['count']:,}")
    console.print(table)
    beams = summary["beams"]
    lines = [
        ("frames", f"{summary['frames']:,}"),
        ("beams", str(beams) if isinstance(beams, int) else ", ".join(map(str, beams)) or "-"),
        (
            "vehicles",
            ", ".join(f"{v} ({n:,} frames)" for v, n in summary["frames_by_vehicle"].items()) or "-",
        ),
        ("duration", f"{summary['duration_s']:.3f} s ({summary['start_s']:.3f} .. {summary['end_s']:.3f})"),
        ("ground truth", "yes" if summary["has_ground_truth"] else "no"),
        ("UAV images", str(summary["images"]) if summary["has_image"] else "no"),
        ("messages", f"{summary['messages']:,}"),
    ]
    facts = Table(show_header=False, box=None)
    facts.add_column(style="bold")
    facts.add_column()
    for k, v in lines:
        facts.add_row(k, v)
    console.print(facts)
    for name, record in summary["metadata"].items():
        meta = Table(title=f"metadata '{name}'", show_header=False)
        meta.add_column(style="bold")
        meta.add_column(overflow="fold")
        for k, v in record.items():
            meta.add_row(k, v if len(v) <= 300 else v[:297] + "...")
        console.print(meta)


def _console() -> Any:
    """A rich console; 120 columns when not on a terminal, so piped tables are not squeezed."""
    from rich.console import Console

    console = Console()
    if not console.is_terminal:
        console.width = 120
    return console
