"""Raw odometry increments of a CARMEN log: layout detection and the per-scan increment.

Radish corrected layout (GMapping output): the first ODOM after scan i−1 resets odometry to scan
i−1's corrected pose and the following ODOMs add raw odometry up to scan i, so
`odom_delta_i = rel(first ODOM after scan i−1, last ODOM before scan i)`: the raw increment in the
previous body frame (the reset changes only the chain's origin). Detected when ≥ 90 % of the scan
intervals start with an ODOM equal to the previous scan's pose. Raw layout: `odom_delta_i =
rel(odometry pose of scan i−1, of scan i)` from the laser lines' own odometry fields. These are the
`v_t`, `θ_t` inputs of thesis §3.3.1. Details: docs/importers.md.
"""

from __future__ import annotations

import numpy as np

from hiermap.importers.carmen_messages import LaserRecord, OdomRecord
from hiermap.se2 import relative

RESET_TOLERANCE = 1e-4
"""|ODOM − scan pose| (m and rad) under which an ODOM right after a scan counts as a reset."""

CORRECTED_MIN_FRACTION = 0.9
"""Share of scan intervals that must start with a reset for the log to count as corrected."""

Scans = list[tuple[LaserRecord, list[OdomRecord]]]  # (scan, ODOMs since the previous scan)


def _is_reset(odom: OdomRecord, scan: LaserRecord) -> bool:
    return bool(np.all(np.abs(odom.pose - scan.robot_pose) <= RESET_TOLERANCE))


def is_corrected_layout(scans: Scans) -> bool:
    """True when the scans follow the Radish corrected layout (an ODOM reset after each scan)."""
    if len(scans) < 2:
        return False
    resets = sum(
        1 for i in range(1, len(scans)) if scans[i][1] and _is_reset(scans[i][1][0], scans[i - 1][0])
    )
    return resets >= CORRECTED_MIN_FRACTION * (len(scans) - 1)


def pose_increments(scans: Scans) -> np.ndarray:
    """Increments (n, 3) between the scans' own robot poses; row 0 is zero.

    Raw layout: those poses are odometry, so this is the raw odometry. Corrected layout: they are the
    corrected poses (the input of synthesized odometry).
    """
    deltas = np.zeros((len(scans), 3), np.float64)
    for i in range(1, len(scans)):
        deltas[i] = relative(scans[i - 1][0].robot_pose, scans[i][0].robot_pose)
    return deltas


def raw_increments(scans: Scans, corrected: bool) -> tuple[np.ndarray, int]:
    """(odom_delta (n, 3) [m, m, rad], intervals without a raw increment). Row 0 is zero.

    In the corrected layout an interval whose chain holds only the reset line has no increment
    (its row stays zero and is counted).
    """
    if not corrected:
        return pose_increments(scans), 0
    deltas = np.zeros((len(scans), 3), np.float64)
    missing = 0
    for i in range(1, len(scans)):
        chain = scans[i][1]
        if len(chain) >= 2:
            deltas[i] = relative(chain[0].pose, chain[-1].pose)
        else:
            missing += 1
    return deltas, missing
