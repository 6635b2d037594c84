"""Scan geometry, maximum range and timestamps of a CARMEN log (decisions in docs/importers.md).

* Bearings of old-format lasers (FLASER/RLASER) follow CARMEN's `readlog.c`: beam 0 at −90°
  (front laser; +90° for the rear laser, which looks backwards), increment 1° for 180/181 beams,
  0.5° for 360/361, 0.25° for 400/401, else fov/(n−1) with a 180° fov. A `PARAM
  laser_front_laser_resolution` (degrees) that fits the beam count overrides the guess.
* Maximum range, first that applies: the caller's value; the ROBOTLASER message's own field;
  `PARAM robot_front_laser_max` (the key MRPT and CARMEN tools read) unless the log contradicts it
  (more than 0.1 % of beams are real returns beyond it: Radish edmonton says 10 m and 34 % of its
  beams are longer); else the largest reading in the log, which in every Radish log is the
  scanner's no-return code (Intel 81.83, ACES 50, Edmonton 51.16, …); else CARMEN's default 80 m.
* Timestamps: the log's ipc_timestamp when sane (finite, ≥ 0, not constant, at most 1 % backward
  steps each ≤ 1 s — Intel has 4 such 6-significant-digit glitches, repaired to previous + 1 ms);
  otherwise `seq × period` (Radish csail, infinite-corridor, orebro have 0 or garbage stamps).
"""

from __future__ import annotations

import logging
import math

import numpy as np

log = logging.getLogger(__name__)

CARMEN_DEFAULT_MAX_RANGE_M = 80.0
"""`carmen_string_to_robot_laser_message_orig` fills maximum_range with 80 m for old-format lines."""

_RESOLUTION_KEYS = {
    "front": ("laser_front_laser_resolution", "laser_frontlaser_resolution"),
    "rear": ("laser_rear_laser_resolution", "laser_rearlaser_resolution"),
}
_MAX_RANGE_KEYS = {"front": "robot_front_laser_max", "rear": "robot_rear_laser_max"}


def guess_angle_increment_rad(n_beams: int) -> float:
    """CARMEN's `carmen_laser_guess_angle_increment` for an old-format scan of n beams."""
    if n_beams in (180, 181):
        return math.pi / 180.0
    if n_beams in (360, 361):
        return math.pi / 360.0
    if n_beams in (400, 401):
        return math.pi / 720.0
    return math.pi / max(n_beams - 1, 1)


def old_format_angles(n_beams: int, side: str, params: dict[str, str]) -> tuple[float, float, str]:
    """(angle_min_rad, angle_increment_rad, source) in the body frame for FLASER/RLASER scans."""
    start = -math.pi / 2.0 if side == "front" else math.pi / 2.0
    for key in _RESOLUTION_KEYS[side]:
        if key in params:
            try:
                res_rad = math.radians(float(params[key]))
            except ValueError:
                log.warning("PARAM %s=%r is not a number; ignored", key, params[key])
                continue
            fits = (n_beams - 1) * res_rad <= math.pi + 1e-6 and n_beams * res_rad >= math.pi - 1e-6
            if res_rad > 0 and fits:
                return start, res_rad, f"PARAM {key}"
            log.warning(
                "PARAM %s=%s does not fit %d beams over 180°; using CARMEN's guess", key, params[key], n_beams
            )
    return start, guess_angle_increment_rad(n_beams), "CARMEN readlog.c guess from beam count"


def choose_max_range(
    all_ranges_m: np.ndarray, side: str, params: dict[str, str], message_max_m: float | None
) -> tuple[float, str]:
    """(max_range_m, source) for the log; `all_ranges_m` is every beam of every scan, flattened."""
    if message_max_m is not None:
        return float(message_max_m), "ROBOTLASER maximum_range field"
    finite = all_ranges_m[np.isfinite(all_ranges_m)]
    top = float(finite.max()) if finite.size else math.nan
    key = _MAX_RANGE_KEYS[side]
    if key in params:
        try:
            declared = float(params[key])
        except ValueError:
            declared = math.nan
        if math.isfinite(declared) and declared > 0:
            beyond = int(np.count_nonzero((finite > declared) & (finite < top - 0.1))) if finite.size else 0
            if beyond <= 0.001 * max(finite.size, 1):
                return declared, f"PARAM {key}"
            log.warning(
                "PARAM %s=%s is contradicted by %d beams between it and %.2f m; using the largest reading",
                key, params[key], beyond, top,
            )
    if math.isfinite(top) and top > 0:
        return top, "largest reading in the log (the scanner's no-return code)"
    return CARMEN_DEFAULT_MAX_RANGE_M, "CARMEN default 80 m"


def choose_stamps(log_stamps_s: np.ndarray, period_s: float) -> tuple[np.ndarray, str, int]:
    """(stamps_s (n,), source, n_repaired): the log's stamps when sane, else seq × period_s."""
    t = np.asarray(log_stamps_s, np.float64)
    n = len(t)
    synth = np.arange(n, dtype=np.float64) * period_s
    if n < 2:
        return (t.copy(), "log", 0) if n and np.isfinite(t).all() and t[0] >= 0 else (synth, "synthesized", 0)
    if not np.isfinite(t).all() or t.min() < 0 or t.max() > 1e11 or np.ptp(t) == 0:
        return synth, "synthesized", 0
    step = np.diff(t)
    backward = step <= 0
    if backward.sum() > max(1, 0.01 * n) or (backward.any() and step[backward].min() < -1.0):
        return synth, "synthesized", 0
    out = t.copy()
    for i in range(1, n):
        if out[i] <= out[i - 1]:
            out[i] = out[i - 1] + 1e-3
    repaired = int(backward.sum())
    return out, "log" if repaired == 0 else "log (repaired)", repaired
