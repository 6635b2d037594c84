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
(`odometry_noise`), for logs whose odometry is unusable (orebro). Geometry, max range and time
stamps: `carmen_scan_config`. Full description: docs/importers.md.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hiermap.errors import InputError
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
from hiermap.importers.se2 import relative_pose
from hiermap.types import Frame

log = logging.getLogger(__name__)

RESET_TOLERANCE = 1e-4
"""|ODOM − scan pose| (m and rad) under which an ODOM right after a scan counts as a reset."""


@dataclass(frozen=True)
class CarmenLog:
    """Frames of one log and what the importer saw and decided (for metadata and summaries)."""

    frames: list[Frame]
    source: str
    lines_read: int
    laser_lines: int  # lines of the laser kind that became frames (before --limit)
    laser_kind: str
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


def _is_reset(odom: OdomRecord, scan: LaserRecord) -> bool:
    return bool(np.all(np.abs(odom.pose - scan.robot_pose) <= RESET_TOLERANCE))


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
    on_progress: Callable[[int, int], None] | None = None,
) -> CarmenLog:
    """Read a CARMEN log (plain or .gz) into frames `seq = 0..n−1` in scan order.

    laser: "front" (FLASER / ROBOTLASER1) or "rear" (RLASER / ROBOTLASER2). limit: keep the first
    N scans. max_range_m: override the log's maximum range (m). synth_period_s: frame spacing when
    the log's stamps are unusable. on_progress(bytes_done, bytes_total) is called while reading.
    Raises InputError (CarmenFormatError for a bad line, with its line number).
    """
    path = Path(path)
    if laser not in ("front", "rear"):
        raise InputError(f"laser={laser!r}: use 'front' or 'rear'")
    if limit is not None and limit < 1:
        raise InputError(f"limit={limit}: must be a positive number of scans")
    if not path.is_file():
        raise InputError(f"{path}: no such log file")
    records, lines_read, skipped, ignored = read_records(path, skip_bad, on_progress)
    params = {r.name: r.value for r in records if isinstance(r, ParamRecord)}
    scans, kind = _select_scans(records, laser, str(path), skip_bad, skipped)
    if not scans:
        raise InputError(f"{path}: no {' / '.join(LASER_FRONT if laser == 'front' else LASER_REAR)} lines")
    laser_lines = len(scans)
    resets = sum(
        1 for i in range(1, len(scans)) if scans[i][1] and _is_reset(scans[i][1][0], scans[i - 1][0])
    )
    corrected = len(scans) >= 2 and resets >= 0.9 * (len(scans) - 1)  # judged on the whole log
    scans = scans[:limit] if limit else scans
    lasers = [s for s, _ in scans]
    n = len(lasers)
    deltas = np.zeros((n, 3), np.float64)
    no_odom = 0
    for i in range(1, n):
        if corrected:
            chain = scans[i][1]
            if len(chain) >= 2:
                deltas[i] = relative_pose(chain[0].pose, chain[-1].pose)
            else:
                no_odom += 1
        else:
            deltas[i] = relative_pose(lasers[i - 1].robot_pose, lasers[i].robot_pose)
    source = "odom-chain" if corrected else "laser-odometry"
    if synth_odometry:
        if not corrected:
            raise InputError(
                f"{path}: synth_odometry needs corrected poses (the Radish corrected layout: an ODOM "
                "reset after each scan), and this log is raw; import it without --synth-odometry"
            )
        truth = np.array([relative_pose(lasers[i - 1].robot_pose, lasers[i].robot_pose) if i else np.zeros(3)
                          for i in range(n)])
        deltas = add_odometry_noise(truth, odom_noise or OdomNoise(), seed)
        source = "synthesized"
    elif corrected and no_odom > 0.5 * max(n - 1, 1):
        raise InputError(
            f"{path}: no usable raw odometry: {no_odom} of {n - 1} scan intervals have no ODOM increment "
            "after the reset line; import with synth_odometry=True (CLI --synth-odometry) to add seeded "
            "noise to the corrected increments instead"
        )

    side_max = lasers[0].max_range_m
    all_ranges = np.concatenate([s.ranges_m for s in lasers])
    max_range, max_range_source = (
        (float(max_range_m), "caller") if max_range_m is not None
        else scan_config.choose_max_range(all_ranges, laser, params, side_max)
    )
    if lasers[0].start_angle_rad is not None:
        angle_min, angle_inc, angle_source = lasers[0].start_angle_rad, lasers[0].angle_increment_rad, kind
    else:
        angle_min, angle_inc, angle_source = scan_config.old_format_angles(
            lasers[0].ranges_m.shape[0], laser, params
        )
    stamps, stamps_source, repaired = scan_config.choose_stamps(
        np.array([s.stamp_s for s in lasers]), synth_period_s
    )
    ranges, zeroed = _clean_ranges([s.ranges_m for s in lasers])
    frames = [
        Frame(
            seq=i,
            stamp_s=float(stamps[i]),
            ranges_m=ranges[i],
            angle_min_rad=float(s.start_angle_rad if s.start_angle_rad is not None else angle_min),
            angle_increment_rad=float(s.angle_increment_rad or angle_inc),
            max_range_m=float(s.max_range_m if max_range_m is None and s.max_range_m else max_range),
            odom_delta=deltas[i].copy(),
            gt_pose=s.robot_pose.copy() if corrected else None,
        )
        for i, s in enumerate(lasers)
    ]
    log.info("%s: %d frames (%s layout, odometry %s)", path, n, "corrected" if corrected else "raw", source)
    return CarmenLog(
        frames=frames, source=str(path), lines_read=lines_read, laser_lines=laser_lines, laser_kind=kind,
        odom_lines=sum(1 for r in records if isinstance(r, OdomRecord)),
        layout="radish-corrected" if corrected else "raw", odometry_source=source,
        steps_without_odometry=no_odom, beams_zeroed=zeroed,
        stamps_source=stamps_source, stamps_repaired=repaired,
        max_range_m=max_range, max_range_source=max_range_source, angle_source=angle_source,
        params=params, skipped=tuple(skipped), ignored_messages=dict(ignored),
    )
