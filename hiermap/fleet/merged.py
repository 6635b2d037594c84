"""The merged fleet map: the union of the vehicles' submap configurations (thesis §4.2.1, per vehicle).

Each vehicle's LCAI stage keeps its own submap chain L(s); registered to the shared UAV image (§4) the
chains live in the image's world frame, so their union is the fleet map. `merge_configurations`
concatenates the chains with a (vehicle, submap id) per row and reports per vehicle the frame its
poses are in (`method`: "odometry" = each vehicle's own dead-reckoning frame, not yet common; an
image-registered method such as "lcai" = the image frame). Cross-vehicle loops (confirmed
`LoopEvent`s with `matched_vehicle`) are listed beside it by the caller.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hiermap.errors import InputError
from hiermap.types import SubmapConfiguration

IMAGE_FRAME_METHODS = ("lcai", "lcai_ga", "appearance_only", "kummerle")


def merge_configurations(configs: Sequence[SubmapConfiguration]) -> dict[str, Any]:
    """JSON-ready union of one configuration per vehicle (the newest version of each is kept).

    Returns {"vehicles": {v: {"n_submaps", "version", "method", "frame"}}, "n_submaps",
    "common_frame": every vehicle in the image frame, "submaps": [{"vehicle", "submap_id", "pose"}]}.
    """
    newest: dict[str, SubmapConfiguration] = {}
    for c in configs:
        if not c.vehicle:
            raise InputError("a submap configuration without a vehicle cannot be merged (set .vehicle)")
        if c.poses.shape != (len(c.submap_ids), 3):
            raise InputError(f"{c.vehicle} configuration v{c.version}: poses {c.poses.shape} for "
                             f"{len(c.submap_ids)} submaps")
        if c.vehicle not in newest or c.version > newest[c.vehicle].version:
            newest[c.vehicle] = c
    vehicles, rows = {}, []
    for v in sorted(newest):
        c = newest[v]
        frame = "image" if c.method in IMAGE_FRAME_METHODS else f"{v} odometry"
        vehicles[v] = {"n_submaps": int(len(c.submap_ids)), "version": int(c.version), "method": c.method,
                       "frame": frame}
        rows += [{"vehicle": v, "submap_id": int(s), "pose": [float(x) for x in p]}
                 for s, p in zip(c.submap_ids, np.asarray(c.poses), strict=True)]
    return {"vehicles": vehicles, "n_submaps": len(rows),
            "common_frame": bool(vehicles) and all(x["frame"] == "image" for x in vehicles.values()),
            "submaps": rows}
