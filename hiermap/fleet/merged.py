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


def register_fleet(frames_by_vehicle: dict[str, Sequence[Any]], image: Any, lcai_cfg: Any = None,
                   min_submap_m: float = 40.0) -> dict[str, Any]:
    """Register every vehicle's submap chain to the shared image (thesis §4, `hiermap.lcai.optimize`)
    and merge them: the fleet map in the image's world frame, scored against ground truth.

    frames_by_vehicle: {vehicle: frames (with gt_pose)}; each chain starts at the vehicle's first
    gt pose (the start pose known in the image frame, e.g. where the vehicle was set down) and is cut
    into submaps of >= `min_submap_m` (as `hiermap eval-lcai`); loops: ground-truth revisit pairs of
    the vehicle itself (`loop_pairs_from_ground_truth`). Returns {"merged": merge_configurations(...),
    "vehicles": {v: {"rms_odometry_m", "rms_lcai_m", "n_submaps", "seconds"}}, "rms_fleet_odometry_m",
    "rms_fleet_lcai_m"} (RMS of all submap origins but each chain's first, eq 4.56).
    """
    from dataclasses import replace

    from hiermap.lcai.config import ConfigurationConfig, LcaiConfig
    from hiermap.lcai.configuration import build_configuration, ground_truth_origins, submap_paths, with_loops
    from hiermap.lcai.evaluation import loop_pairs_from_ground_truth, submap_errors
    from hiermap.lcai.optimize import optimize
    from hiermap.segmentation import SegmentationConfig, Segmenter

    cfg = lcai_cfg if lcai_cfg is not None else LcaiConfig()
    out: dict[str, Any] = {"vehicles": {}}
    finals, errs_o, errs_l = [], [], []
    for v, frames in sorted(frames_by_vehicle.items()):
        seg = Segmenter(SegmentationConfig(min_submap_m=min_submap_m))
        labels = [seg.step(f) for f in frames]
        conf, clouds = build_configuration(frames, labels, ConfigurationConfig(),
                                           start_pose=frames[0].gt_pose)
        conf = with_loops(conf, loop_pairs_from_ground_truth(frames, labels))
        res = optimize(conf, clouds, image, cfg, paths=submap_paths(frames, labels, frames[0].gt_pose))
        gt = ground_truth_origins(frames, labels)
        rms_o, e_o = submap_errors(conf.poses, gt)
        rms_l, e_l = submap_errors(res.final.poses, gt)
        errs_o.append(e_o[1:])
        errs_l.append(e_l[1:])
        finals.append(replace(res.final, vehicle=v))
        out["vehicles"][v] = {"n_submaps": int(len(conf.submap_ids)), "rms_odometry_m": rms_o,
                              "rms_lcai_m": rms_l, "seconds": float(res.seconds.get("total", float("nan"))),
                              "reason": res.reason}
    out["merged"] = merge_configurations(finals)
    out["rms_fleet_odometry_m"] = float(np.sqrt(np.mean(np.concatenate(errs_o) ** 2)))
    out["rms_fleet_lcai_m"] = float(np.sqrt(np.mean(np.concatenate(errs_l) ** 2)))
    return out
