"""`hiermap sim`: simulated runs (jungle or OSM world) with ground truth -> one MCAP recording.

`hiermap bench sim` times the simulator stages and prints a table (implementation in `hiermap.sim`).
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Any

import typer

from hiermap.errors import ConfigError


class World(str, Enum):
    jungle = "jungle"
    osm = "osm"


def _offset(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        dx, dy = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--image-offset-m: {text!r} is not 'dx,dy' in metres (e.g. 3.0,-1.5)") from None
    return dx, dy


def build_config(world: World, base: dict[str, Any], overrides: dict[str, Any]) -> Any:
    """Merge a config file dict with CLI overrides into a validated JungleConfig / OsmConfig."""
    from pydantic import ValidationError

    from hiermap.sim import JungleConfig, OsmConfig

    cls = JungleConfig if world is World.jungle else OsmConfig
    data = json.loads(json.dumps(base))
    for key, value in overrides.items():
        if value is None:
            continue
        node = data
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        errs = "; ".join(
            f"{'.'.join(map(str, e['loc']))}={e.get('input')!r}: {e['msg']}" for e in exc.errors()
        )
        raise ConfigError(f"invalid {cls.__name__}: {errs}") from None


def _load_config_file(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--config {str(path)!r}: cannot read a JSON config ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"--config {str(path)!r}: the top level must be a JSON object")
    return data


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("sim")
    def sim(
        output: Path = typer.Option(..., "--output", "-o", help="MCAP recording to write."),
        world: World = typer.Option(World.jungle, help="jungle (thesis §3.6.2) or osm (real road map)."),
        osm: Path | None = typer.Option(None, help="OSM extract (.osm/.osm.gz); implies --world osm."),
        seed: int | None = typer.Option(None, min=0, help="Seed of every random stream (default 0)."),
        frames: int | None = typer.Option(None, "--frames", min=2, help="Stop after N frames per vehicle."),
        length_m: float | None = typer.Option(None, "--length-m", help="Route length per vehicle (m)."),
        vehicles: int | None = typer.Option(None, min=1, max=4, help="Vehicles in the same world (fleet)."),
        image_blur: float | None = typer.Option(None, "--image-blur", help="Gaussian blur sigma (px)."),
        image_noise: float | None = typer.Option(None, "--image-noise", help="Additive noise sigma (grey)."),
        image_m_per_px: float | None = typer.Option(None, "--image-m-per-px", help="Image scale (m/px)."),
        image_offset_m: str | None = typer.Option(None, "--image-offset-m", help="Georef error 'dx,dy' m."),
        image_rotation_deg: float | None = typer.Option(None, "--image-rotation-deg", help="Georef error."),
        max_range_m: float | None = typer.Option(None, "--max-range-m", help="Laser max range (m)."),
        speed_mps: float | None = typer.Option(None, "--speed-mps", help="Nominal vehicle speed (m/s)."),
        config: Path | None = typer.Option(None, help="JSON file with JungleConfig/OsmConfig fields."),
        foxglove: bool = typer.Option(True, help="Also write Foxglove scan/odom/gt/image channels."),
        foxglove_scan_every: int = typer.Option(
            1, "--foxglove-scan-every", min=1, help="Write every N-th scan to Foxglove (smaller files)."
        ),
    ) -> None:
        """Simulate laser + odometry runs with ground truth and a georeferenced top-view image.

        The jungle world is a track network through dense unstructured vegetation (no landmarks),
        the osm world drives a real road graph with building outlines. Vehicles revisit places in
        the same and in the opposite direction. Everything is a pure function of the seed: the same
        command writes the same bytes. With --vehicles 2 all vehicles go into the one file
        (frames on hiermap/<ugvN>/frame, one shared image on hiermap/uav/uav1/image).

        Examples:

          hiermap sim -o jungle.mcap

          hiermap sim -o short.mcap --seed 3 --frames 500 --image-blur 2 --image-offset-m 4,-2

          hiermap sim -o fleet.mcap --vehicles 2 --length-m 800

          hiermap sim -o monaco.mcap --osm monaco.osm.gz
        """
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

        from hiermap.sim import simulate_jungle, simulate_osm
        from schemas.recording import RecordingWriter

        if frames is not None and length_m is not None:
            raise ConfigError("--frames and --length-m: give one of them, not both")
        if osm is not None:
            world = World.osm
        if world is World.osm and osm is None:
            raise ConfigError("--world osm needs --osm FILE (e.g. osm_roadmap_fixtures/monaco.osm.gz)")
        overrides = {
            "seed": seed, "n_frames": frames, "length_m": length_m, "vehicles": vehicles,
            "image.blur_px": image_blur, "image.noise_std": image_noise, "image.m_per_px": image_m_per_px,
            "image.offset_m": _offset(image_offset_m), "image.rotation_deg": image_rotation_deg,
            "laser.max_range_m": max_range_m, "motion.speed_mps": speed_mps,
        }
        cfg = build_config(world, _load_config_file(config), overrides)
        console = Console(stderr=True)
        cols = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), TimeElapsedColumn())
        with Progress(*cols, console=console, transient=True) as bar:
            tasks: list[Any] = []

            def progress(done: int, total: int) -> None:
                if done == 1 or not tasks:  # a new vehicle starts at its first frame
                    tasks.append(bar.add_task(f"vehicle {len(tasks) + 1}: laser scans", total=total))
                bar.update(tasks[-1], completed=done)

            if world is World.osm:
                assert osm is not None
                runs = simulate_osm(osm, cfg, progress=progress)
            else:
                runs = simulate_jungle(cfg, progress=progress)
        meta = dict(runs[0].metadata)
        meta["vehicles"] = ",".join(r.vehicle for r in runs)
        for r in runs[1:]:
            for k in ("n_frames", "length_m", "duration_s", "route_same_direction_revisits",
                      "route_opposite_direction_revisits"):
                if k in r.metadata:
                    meta[f"{r.vehicle}.{k}"] = r.metadata[k]
        order = sorted(((f.stamp_s, i, j) for i, r in enumerate(runs) for j, f in enumerate(r.frames)))
        with RecordingWriter(
            output, vehicle=runs[0].vehicle, metadata=meta, foxglove=foxglove,
            foxglove_scan_every=foxglove_scan_every,
        ) as w:
            w.write_image(runs[0].image)
            for _, i, j in order:
                w.write_frame(runs[i].frames[j], vehicle=runs[i].vehicle)
        for r in runs:
            console.print(f"{r.vehicle}: {r.metadata['n_frames']} frames, {r.metadata['length_m']} m, "
                          f"revisits same/opposite {r.metadata.get('route_same_direction_revisits', '?')}/"
                          f"{r.metadata.get('route_opposite_direction_revisits', '?')}")
        console.print(f"wrote {output} ({output.stat().st_size / 1e6:.1f} MB)")

    @bench.command("sim")
    def bench_sim(
        frames: int = typer.Option(2000, min=10, help="Frames to simulate."),
        seed: int = typer.Option(0, min=0),
    ) -> None:
        """Time the simulator stages on the default jungle world and print a table.

        Example: hiermap bench sim --frames 3000
        """
        import time

        import numpy as np
        from rich.console import Console
        from rich.table import Table

        from hiermap.sim import JungleConfig
        from hiermap.sim import rng as rngs
        from hiermap.sim.image import render_image
        from hiermap.sim.jungle import build_jungle_world
        from hiermap.sim.laser import LaserNoise, RayCaster
        from hiermap.sim.route import route_polyline, walk_route
        from hiermap.sim.trajectory import drive

        cfg = JungleConfig(seed=seed, n_frames=frames)
        rows = []
        t = time.perf_counter()
        w = build_jungle_world(cfg)
        rows.append(("world generation", time.perf_counter() - t, f"{len(w.circles)} trunks, "
                     f"{len(w.segments)} segments"))
        t = time.perf_counter()
        pts = np.concatenate(w.roads.polylines)
        img, _ = render_image(w, cfg.image, rngs.stream(seed, rngs.IMAGE), np.r_[pts.min(0), pts.max(0)])
        h, w_px = img.pixels.shape[:2]
        rows.append(("image render", time.perf_counter() - t, f"{w_px}x{h} px"))
        t = time.perf_counter()
        steps = walk_route(w.roads, rngs.stream(seed, rngs.ROUTE), frames / 10 * 4.0 + 50)
        tr = drive(route_polyline(w.roads, steps), cfg.motion, rngs.stream(seed, rngs.MOTION), 1.5,
                   n_frames=frames)
        rows.append(("route + trajectory", time.perf_counter() - t, f"{frames} poses"))
        caster, noise = RayCaster(w, cfg.laser), LaserNoise(cfg.laser, rngs.stream(seed, rngs.LASER))
        t = time.perf_counter()
        for p in tr.poses:
            noise.apply(caster.cast(p), 0.0, 0.0)
        dt = time.perf_counter() - t
        rows.append(("laser scans", dt, f"{frames} x {cfg.laser.n_beams} beams, "
                     f"{1e3 * dt / frames:.2f} ms/scan, {frames / dt:.0f} scans/s"))
        table = Table(title=f"hiermap sim (jungle, seed {seed})")
        for c in ("stage", "seconds", "detail"):
            table.add_column(c)
        for name, sec, detail in rows:
            table.add_row(name, f"{sec:.3f}", detail)
        Console().print(table)
