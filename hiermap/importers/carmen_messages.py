"""Parsing single CARMEN log lines into typed records (the CARMEN logger's text format).

One message per line: `NAME [contents] ipc_timestamp ipc_hostname logger_timestamp`. The layouts
read here (from the CARMEN logger documentation and `readlog.c`):

* `FLASER n r1..rn x y theta odom_x odom_y odom_theta ts host ts` (front laser, old format;
  `RLASER` is the rear laser). x y theta is the laser pose, odom_* the robot's odometry pose.
* `ROBOTLASER1 laser_type start_angle fov angular_resolution max_range accuracy remission_mode
  n r1..rn n_rem rem1..rem_nrem laser_x laser_y laser_theta robot_x robot_y robot_theta
  tv rv forward_safety_dist side_safety_dist turn_axis ts host ts` (`ROBOTLASER2`: rear).
* `ODOM x y theta tv rv accel ts host ts`; `PARAM name value [ts host ts]`; `#` comments.

Anything else (NEFF, SYNC, TRUEPOS, RAWLASER*, …) is returned as `None` and counted by the caller.
A line that names a known message but does not fit its layout raises `CarmenFormatError` with the
file, the 1-based line number and what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hiermap.errors import InputError

LASER_FRONT = ("FLASER", "ROBOTLASER1")
LASER_REAR = ("RLASER", "ROBOTLASER2")


class CarmenFormatError(InputError):
    """A CARMEN log line that does not fit its message layout (names file, line and problem)."""

    def __init__(self, path: str, line_no: int, problem: str) -> None:
        super().__init__(
            f"{path}:{line_no}: {problem} (fix the line, or pass skip_bad=True / --skip-bad to skip it)"
        )
        self.path = path
        self.line_no = line_no
        self.problem = problem


@dataclass(frozen=True)
class LaserRecord:
    """One laser message. Angles are None for old-format lines (the caller guesses them)."""

    line_no: int
    kind: str
    ranges_m: np.ndarray  # (n,) float32 as logged
    laser_pose: np.ndarray  # (3,) laser pose as logged (world/odometry frame)
    robot_pose: np.ndarray  # (3,) robot odometry pose as logged
    stamp_s: float
    start_angle_rad: float | None = None
    angle_increment_rad: float | None = None
    max_range_m: float | None = None


@dataclass(frozen=True)
class OdomRecord:
    line_no: int
    pose: np.ndarray  # (3,) x_m, y_m, theta_rad
    stamp_s: float


@dataclass(frozen=True)
class ParamRecord:
    line_no: int
    name: str
    value: str


Record = LaserRecord | OdomRecord | ParamRecord


def _floats(tokens: list[str], start: int, count: int, what: str, path: str, line_no: int) -> np.ndarray:
    if len(tokens) < start + count:
        raise CarmenFormatError(
            path, line_no, f"{tokens[0]} ends early: expected {count} {what} from token {start}, "
            f"the line has only {len(tokens)} tokens"
        )
    try:
        return np.array(tokens[start : start + count], dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens[start : start + count] if not _is_float(t))
        raise CarmenFormatError(path, line_no, f"{tokens[0]} {what}: {bad!r} is not a number") from None


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _count(tokens: list[str], index: int, what: str, path: str, line_no: int) -> int:
    if len(tokens) <= index:
        raise CarmenFormatError(path, line_no, f"{tokens[0]} ends before its {what}")
    token = tokens[index]
    if not token.isdigit() or int(token) < 1:
        raise CarmenFormatError(path, line_no, f"{tokens[0]} {what} {token!r} is not a positive integer")
    return int(token)


def _pose(values: np.ndarray, what: str, tokens: list[str], path: str, line_no: int) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise CarmenFormatError(path, line_no, f"{tokens[0]} {what} {values.tolist()} is not finite")
    return values.astype(np.float64)


def _stamp(tokens: list[str], index: int, path: str, line_no: int) -> float:
    value = _floats(tokens, index, 1, "timestamp", path, line_no)[0]
    return float(value)  # sanity (finite, increasing) is judged over the whole log by the caller


def _old_laser(tokens: list[str], path: str, line_no: int) -> LaserRecord:
    n = _count(tokens, 1, "number of readings", path, line_no)
    if len(tokens) != n + 11:
        raise CarmenFormatError(
            path, line_no, f"{tokens[0]} declares {n} readings, so it needs {n + 11} tokens "
            f"(name, n, {n} ranges, 6 pose values, ts host ts) but has {len(tokens)}"
        )
    ranges = _floats(tokens, 2, n, "range readings", path, line_no)
    poses = _floats(tokens, 2 + n, 6, "poses (x y theta odom_x odom_y odom_theta)", path, line_no)
    return LaserRecord(
        line_no=line_no,
        kind=tokens[0],
        ranges_m=ranges.astype(np.float32),
        laser_pose=_pose(poses[:3], "laser pose", tokens, path, line_no),
        robot_pose=_pose(poses[3:], "odometry pose", tokens, path, line_no),
        stamp_s=_stamp(tokens, 8 + n, path, line_no),
    )


def _robot_laser(tokens: list[str], path: str, line_no: int) -> LaserRecord:
    config = _floats(tokens, 1, 7, "laser config", path, line_no)
    start_angle, fov, resolution, max_range = (float(v) for v in config[1:5])
    if not (math.isfinite(resolution) and resolution > 0 and math.isfinite(max_range) and max_range > 0):
        raise CarmenFormatError(
            path, line_no, f"{tokens[0]} angular_resolution {resolution} / maximum_range {max_range} "
            "must be positive"
        )
    if not math.isfinite(start_angle) or not math.isfinite(fov):
        raise CarmenFormatError(path, line_no, f"{tokens[0]} start_angle {start_angle} is not finite")
    n = _count(tokens, 8, "number of readings", path, line_no)
    ranges = _floats(tokens, 9, n, "range readings", path, line_no)
    i = 9 + n
    if len(tokens) <= i or not tokens[i].isdigit():
        raise CarmenFormatError(path, line_no, f"{tokens[0]} number of remissions missing or not an integer")
    i += 1 + int(tokens[i])
    if len(tokens) != i + 14:
        raise CarmenFormatError(
            path, line_no, f"{tokens[0]} with {n} readings needs {i + 14} tokens (… 6 pose values, tv rv "
            f"forward/side safety dist turn_axis, ts host ts) but has {len(tokens)}"
        )
    poses = _floats(tokens, i, 6, "laser and robot poses", path, line_no)
    rest = _floats(tokens, i + 6, 5, "tv rv forward/side safety dist turn_axis", path, line_no)
    del rest
    laser_pose = _pose(poses[:3], "laser pose", tokens, path, line_no)
    robot_pose = _pose(poses[3:], "robot pose", tokens, path, line_no)
    mount_rad = math.atan2(
        math.sin(laser_pose[2] - robot_pose[2]), math.cos(laser_pose[2] - robot_pose[2])
    )  # laser yaw on the robot: bearings are turned into the body frame
    return LaserRecord(
        line_no=line_no,
        kind=tokens[0],
        ranges_m=ranges.astype(np.float32),
        laser_pose=laser_pose,
        robot_pose=robot_pose,
        stamp_s=_stamp(tokens, i + 11, path, line_no),
        start_angle_rad=start_angle + mount_rad,
        angle_increment_rad=resolution,
        max_range_m=max_range,
    )


def parse_line(line: str, line_no: int, path: str) -> Record | None:
    """Parse one log line (1-based `line_no`); None for comments, blanks and unread messages."""
    tokens = line.split()
    if not tokens or tokens[0].startswith("#"):
        return None
    name = tokens[0]
    if name in ("FLASER", "RLASER"):
        return _old_laser(tokens, path, line_no)
    if name in ("ROBOTLASER1", "ROBOTLASER2"):
        return _robot_laser(tokens, path, line_no)
    if name == "ODOM":
        if len(tokens) != 10:
            raise CarmenFormatError(
                path, line_no, f"ODOM needs 10 tokens (ODOM x y theta tv rv accel ts host ts), "
                f"has {len(tokens)}"
            )
        values = _floats(tokens, 1, 6, "x y theta tv rv accel", path, line_no)
        pose = _pose(values[:3], "pose", tokens, path, line_no)
        return OdomRecord(line_no, pose, _stamp(tokens, 7, path, line_no))
    if name == "PARAM":
        if len(tokens) < 3:
            raise CarmenFormatError(path, line_no, "PARAM needs a name and a value")
        return ParamRecord(line_no, tokens[1], tokens[2])
    return None
