"""CARMEN log → `Frame` stream (scans + raw odometry increments + reference poses).

The pipeline's input (thesis §3.3.1: a range scan z_t plus travelled distance v_t and heading θ_t)
is read from CARMEN logs, plain or gzipped. Two layouts are recognised automatically:

* **Radish corrected** (GMapping output, `/work/shared/datasets/radish_corrected_carmen`): each
  laser line carries the corrected (SLAM) pose; the first ODOM after it resets odometry to that
  pose and the following ODOMs add raw odometry up to the next scan. Detected when ≥ 90 % of the
  scans are followed by an ODOM equal to their pose. Then `odom_delta_i = rel(first ODOM after
  scan i−1, last ODOM before scan i)` (the raw increment, in the previous body frame) and
  `gt_pose_i` = the corrected pose.
* **Raw**: `odom_delta_i = rel(odometry pose of scan i−1, of scan i)` from the laser lines' own
  odometry fields; no reference pose.

`synth_odometry=True` replaces the increments by seeded noisy copies of the corrected ones
(`odometry_noise`), for logs whose odometry is unusable (orebro). Odometry: `carmen_odometry`;
geometry, max range and time stamps: `carmen_scan_config`; options: `CarmenImportConfig`.
Full description: docs/importers.md.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from hiermap.errors import ConfigError, InputError
from hiermap.importers import carmen_odometry as odometry
from hiermap.importers import carmen_scan_config as scan_config
from hiermap.importers.carmen_file import read_records
from hiermap.importers.carmen_messages import (
    LASER_FRONT,
    LASER_REAR,
    CarmenFormatError,
    LaserRecord,
    OdomRecord,
    ParamRecord,
)
from hiermap.importers.odometry_noise import OdomNoise, add_odometry_noise
from hiermap.types import Frame

log = logging.getLogger(__name__)


class CarmenImportConfig(BaseModel):
    """Options of the CARMEN importer (defaults import a Radish corrected log as it is)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    synth_odometry: bool = Field(False, description="noisy corrected increments, not the log's odometry")
    seed: int = Field(0, ge=0, description="seed of the synthesized-odometry noise")
    skip_bad: bool = Field(False, description="skip and list malformed lines instead of failing")
    odom_noise: OdomNoise = Field(default_factory=OdomNoise)
    limit: int | None = Field(None, ge=1, description="keep only the first N scans")
    laser: Literal["front", "rear"] = "front"
    max_range_m: float | None = Field(None, gt=0.0, description="override the log's maximum range")
    synth_period_s: float = Field(1.0, gt=0.0, description="frame spacing when the log's stamps are unusable")


@dataclass(frozen=True)
class CarmenLog:
    """Frames of one log and what the importer saw and decided (for metadata and summaries)."""

    frames: list[Frame]
    source: str
    lines_read: int
    laser_lines: int  # lines of the laser kind that became frames (before --limit)
    laser_kind: str
    config: CarmenImportConfig
    odom_lines: int
    layout: str  # "radish-corrected" | "raw"
    odometry_source: str  # "odom-chain" | "laser-odometry" | "synthesized"
    steps_without_odometry: int
    beams_zeroed: int  # NaN / negative / -inf readings stored as 0.0 (the wire's "no reading" code)
    stamps_source: str
    stamps_repaired: int
    max_range_m: float
    max_range_source: str
    angle_source: str
    params: dict[str, str] = field(default_factory=dict)
    skipped: tuple[tuple[int, str], ...] = ()  # (1-based line number, problem)
    ignored_messages: dict[str, int] = field(default_factory=dict)

    @property
    def n_beams(self) -> int:
        return self.frames[0].n_beams if self.frames else 0

    @property
    def has_ground_truth(self) -> bool:
        return bool(self.frames) and self.frames[0].gt_pose is not None


def _select_scans(records: list, side: str, path: str, skip_bad: bool, skipped: list) -> tuple[list, str]:
    """[(scan, [ODOMs since the previous scan])], and the laser kind used."""
    old_kind, new_kind = LASER_FRONT if side == "front" else LASER_REAR
    kinds = {r.kind for r in records if isinstance(r, LaserRecord)}
    kind = new_kind if new_kind in kinds else old_kind  # newer logs write both: keep the richer one
    scans: list[tuple[LaserRecord, list[OdomRecord]]] = []
    odoms: list[OdomRecord] = []
    for rec in records:
        if isinstance(rec, OdomRecord):
            odoms.append(rec)
        elif isinstance(rec, LaserRecord) and rec.kind == kind:
            if scans and rec.ranges_m.shape != scans[0][0].ranges_m.shape:
                problem = (
                    f"{kind} has {rec.ranges_m.shape[0]} beams but the log's scans have "
                    f"{scans[0][0].ranges_m.shape[0]}; a recording needs one beam count"
                )
                if not skip_bad:
                    raise CarmenFormatError(path, rec.line_no, problem)
                skipped.append((rec.line_no, problem))
                continue
            scans.append((rec, odoms))
            odoms = []
    return scans, kind


def _clean_ranges(scans: list[np.ndarray]) -> tuple[list[np.ndarray], int]:
    """Readings that are NaN, negative or -inf become 0.0 ("no valid reading"); +inf stays."""
    out, zeroed = [], 0
    for r in scans:
        bad = np.isnan(r) | (r < 0)
        if bad.any():
            r = np.where(bad, np.float32(0.0), r).astype(np.float32)
            zeroed += int(bad.sum())
        out.append(r)
    return out, zeroed


def _config(**options: object) -> CarmenImportConfig:
    try:
        return CarmenImportConfig(**options)
    except ValidationError as exc:
        err = exc.errors()[0]
        name = ".".join(str(p) for p in err["loc"])
        raise ConfigError(f"CARMEN import option {name}={err.get('input')!r}: {err['msg']}") from None


def read_carmen(
    path: str | os.PathLike,
    *,
    synth_odometry: bool = False,
    seed: int = 0,
    skip_bad: bool = False,
    odom_noise: OdomNoise | None = None,
    limit: int | None = None,
    laser: str = "front",
    max_range_m: float | None = None,
    synth_period_s: float = 1.0,
    config: CarmenImportConfig | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> CarmenLog:
    """Read a CARMEN log (plain or .gz) into frames `seq = 0..n−1` in scan order.

    The options are the fields of `CarmenImportConfig` (or pass `config=` instead). laser: "front"
    (FLASER / ROBOTLASER1) or "rear" (RLASER / ROBOTLASER2). limit: keep the first N scans.
    max_range_m: override the log's maximum range (m). synth_period_s: frame spacing when the log's
    stamps are unusable. on_progress(bytes_done, bytes_total) is called while reading.
    Raises InputError (CarmenFormatError for a bad line, with its line number), ConfigError.
    """
    cfg = config or _config(
        synth_odometry=synth_odometry, seed=seed, skip_bad=skip_bad, odom_noise=odom_noise or OdomNoise(),
        limit=limit, laser=laser, max_range_m=max_range_m, synth_period_s=synth_period_s,
    )
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such log file")
    records, lines_read, skipped, ignored = read_records(path, cfg.skip_bad, on_progress)
    params = {r.name: r.value for r in records if isinstance(r, ParamRecord)}
    scans, kind = _select_scans(records, cfg.laser, str(path), cfg.skip_bad, skipped)
    if not scans:
        kinds = " / ".join(LASER_FRONT if cfg.laser == "front" else LASER_REAR)
        raise InputError(f"{path}: no {kinds} lines")
    laser_lines = len(scans)
    corrected = odometry.is_corrected_layout(scans)  # judged on the whole log, even with a limit
    scans = scans[: cfg.limit] if cfg.limit else scans
    lasers = [s for s, _ in scans]
    deltas, no_odom = odometry.raw_increments(scans, corrected)
    source = "odom-chain" if corrected else "laser-odometry"
    if cfg.synth_odometry:
        if not corrected:
            raise InputError(
                f"{path}: synth_odometry needs corrected poses (the Radish corrected layout: an ODOM "
                "reset after each scan), and this log is raw; import it without --synth-odometry"
            )
        deltas = add_odometry_noise(odometry.pose_increments(scans), cfg.odom_noise, cfg.seed)
        source = "synthesized"
    elif corrected and no_odom > 0.5 * max(len(scans) - 1, 1):
        raise InputError(
            f"{path}: no usable raw odometry: {no_odom} of {len(scans) - 1} scan intervals have no ODOM "
            "increment after the reset line; import with synth_odometry=True (CLI --synth-odometry) to "
            "add seeded noise to the corrected increments instead"
        )

    if cfg.max_range_m is not None:
        max_range, max_range_source = cfg.max_range_m, "caller"
    else:
        all_ranges = np.concatenate([s.ranges_m for s in lasers])
        max_range, max_range_source = scan_config.choose_max_range(
            all_ranges, cfg.laser, params, lasers[0].max_range_m
        )
    if lasers[0].start_angle_rad is not None:
        angle_min, angle_inc, angle_source = lasers[0].start_angle_rad, lasers[0].angle_increment_rad, kind
    else:
        angle_min, angle_inc, angle_source = scan_config.old_format_angles(
            lasers[0].ranges_m.shape[0], cfg.laser, params
        )
    stamps, stamps_source, repaired = scan_config.choose_stamps(
        np.array([s.stamp_s for s in lasers]), cfg.synth_period_s
    )
    ranges, zeroed = _clean_ranges([s.ranges_m for s in lasers])
    frames = [
        Frame(
            seq=i,
            stamp_s=float(stamps[i]),
            ranges_m=ranges[i],
            angle_min_rad=float(s.start_angle_rad if s.start_angle_rad is not None else angle_min),
            angle_increment_rad=float(s.angle_increment_rad or angle_inc),
            max_range_m=float(s.max_range_m if cfg.max_range_m is None and s.max_range_m else max_range),
            odom_delta=deltas[i].copy(),
            gt_pose=s.robot_pose.copy() if corrected else None,
        )
        for i, s in enumerate(lasers)
    ]
    log.info("%s: %d frames (%s layout, odometry %s)", path, len(frames), "corrected" if corrected else "raw",
             source)
    return CarmenLog(
        frames=frames, source=str(path), lines_read=lines_read, laser_lines=laser_lines, laser_kind=kind,
        config=cfg, odom_lines=sum(1 for r in records if isinstance(r, OdomRecord)),
        layout="radish-corrected" if corrected else "raw", odometry_source=source,
        steps_without_odometry=no_odom, beams_zeroed=zeroed,
        stamps_source=stamps_source, stamps_repaired=repaired,
        max_range_m=max_range, max_range_source=max_range_source, angle_source=angle_source,
        params=params, skipped=tuple(skipped), ignored_messages=dict(ignored),
    )
