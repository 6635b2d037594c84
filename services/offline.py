"""Offline runner: the whole method in one process over a recording (`hiermap run`).

Reads the frames of one vehicle from an MCAP recording, runs `hiermap.pipeline.HierMapper` frame by
frame, and writes a new MCAP with, on the typed channels of `schemas.keys` (the SAME channels,
schemas and codec bytes the distributed recorder writes, via `RecordingWriter.write_message`):

* `<p>/<v>/frame` — the input frames (so evaluation has the ground truth), plus the Foxglove scan,
  odometry and ground-truth channels that `write_frame` adds;
* `<p>/<v>/label`, `eigen/frame`, `eigen/model` (on each rebuild), `belief`, `loop`, and `verify`
  (one `Verification` per frame, unless the config sets `verify.enabled: false`);
* `<p>/<v>/diag` — one Diagnostics message at the end: frames, rejected frames, verified frames,
  the time spent in the verify stage (`verify_us_total`, µs) and the per-frame latency of
  `HierMapper.step` (mean/p50/p99/max ms) that `hiermap eval` reports as ms/frame;
* `/<v>/graph` — a `foxglove.SceneUpdate` topological graph (nodes as spheres at their dead-reckoned
  positions coloured by the current belief, consecutive nodes joined, confirmed loop closures as
  red lines), written every `scene_every` frames and at the end (not every frame: files stay small);
* metadata "hiermap": source recording, `config` (the effective `PipelineConfig` as JSON), runner.

`--set key=value` overrides use dotted PipelineConfig paths (`bayes.sigma_t=2`,
`eigenspace.n_components=20`); values are parsed as JSON when they parse, else taken as strings.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hiermap.errors import ConfigError, InputError

log = logging.getLogger(__name__)
SERVICE = "offline"


def apply_overrides(cfg: Any, sets: Sequence[str]) -> Any:
    """A new PipelineConfig from `cfg` with `--set key=value` overrides (dotted keys, validated).

    Values are parsed as JSON when they parse (`2`, `true`, `"x"`, `[1, 2]`), else taken as strings."""
    from hiermap.eval.ablation import override

    updates: dict[str, Any] = {}
    for item in sets:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value, e.g. --set bayes.gamma=0.5")
        key, raw = item.split("=", 1)
        try:
            updates[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            updates[key.strip()] = raw
    return override(cfg, updates)


def load_config(path: str | None, sets: Sequence[str] = ()) -> Any:
    """PipelineConfig from an optional JSON/YAML file plus `--set` overrides."""
    from services.common import load_pipeline_config

    return apply_overrides(load_pipeline_config(path), sets)


def _compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * delta[0] - s * delta[1], pose[1] + s * delta[0] + c * delta[1],
                     pose[2] + delta[2]])


def _color(p: float) -> dict[str, float]:
    """Belief p in [0, 1] -> grey (0) to green (1)."""
    p = float(min(max(p, 0.0), 1.0))
    return {"r": 0.6 * (1 - p), "g": 0.6 + 0.4 * p, "b": 0.6 * (1 - p), "a": 0.9}


def _pt(xy: np.ndarray) -> dict[str, float]:
    return {"x": float(xy[0]), "y": float(xy[1]), "z": 0.0}


def scene_update(node_xy: dict[int, np.ndarray], belief: Any, loops: Sequence[tuple[int, int]],
                 stamp_s: float, frame_id: str = "world") -> dict:
    """foxglove.SceneUpdate payload of the topological graph (node_xy: node id -> (2,) world xy)."""
    from schemas import foxglove as fg

    probs = {p.node_id: p.prob for p in belief.topk}
    ids = sorted(node_xy)
    spheres = []
    for nid in ids:
        x, y = node_xy[nid]
        size = 1.2 if (belief.relocalized and nid == belief.node_id) else 0.6
        color = _color(probs.get(nid, 0.0))
        if nid == belief.node_id and not belief.relocalized:
            color = {"r": 0.2, "g": 0.4, "b": 1.0, "a": 1.0}  # the node being built (T^0)
        spheres.append({"pose": fg.pose2d(x, y), "size": {"x": size, "y": size, "z": size}, "color": color})
    lines = []
    if len(ids) > 1:
        lines.append({"type": 0, "pose": fg.pose2d(0, 0), "thickness": 0.1, "scale_invariant": False,
                      "points": [_pt(node_xy[i]) for i in ids],
                      "color": {"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.8}, "colors": [], "indices": []})
    pts = []
    for a, b in loops:
        if a in node_xy and b in node_xy:
            pts += [_pt(node_xy[a]), _pt(node_xy[b])]
    if pts:
        lines.append({"type": 2, "pose": fg.pose2d(0, 0), "thickness": 0.15, "scale_invariant": False,
                      "points": pts, "color": {"r": 1.0, "g": 0.1, "b": 0.1, "a": 1.0}, "colors": [],
                      "indices": []})
    entity = {"timestamp": fg.time(stamp_s), "frame_id": frame_id, "id": "topological_graph",
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
              "metadata": [{"key": "seq", "value": str(belief.seq)}], "arrows": [], "cubes": [],
              "spheres": spheres, "cylinders": [], "lines": lines, "triangles": [], "texts": [], "models": []}
    return {"deletions": [], "entities": [entity]}


class _TimedVerifier:
    """Wraps the pipeline's verifier to add up the time its `step` takes (the verify share of ms/frame)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.total_s = 0.0

    def step(self, *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.inner.step(*args)
        finally:
            self.total_s += time.perf_counter() - t0


@dataclass(frozen=True)
class RunSummary:
    frames: int
    rejected: int
    submaps: int
    nodes: int
    loop_events: dict[str, int]
    ms_per_frame: float
    output: str


def run_offline(
    input_path: str | Path,
    output_path: str | Path,
    cfg: Any = None,
    *,
    vehicle: str | None = None,
    scene_every: int = 100,
    limit: int | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> RunSummary:
    """Run the method over `input_path` and record everything into `output_path` (see module doc).

    on_frame(i, n) is called after each frame (progress bars)."""
    from hiermap.pipeline import HierMapper, PipelineConfig
    from hiermap.segmentation import FrameRejected
    from schemas import messages as m
    from schemas.keys import Keys
    from schemas.recording import RecordingWriter, read_frames, read_metadata

    if scene_every < 1:
        raise InputError(f"scene_every={scene_every}: must be >= 1 frame")
    cfg = cfg if cfg is not None else PipelineConfig()
    src = Path(input_path)
    if Path(output_path).resolve() == src.resolve():
        raise InputError(f"output {output_path} is the input recording; choose another -o path")
    meta_in = read_metadata(src).get("hiermap", {})
    frames = list(read_frames(src, vehicle=vehicle))
    if limit is not None:
        frames = frames[:limit]
    if not frames:
        raise InputError(f"{src}: no frames to run on")
    v = vehicle or meta_in.get("vehicle", "ugv1")
    prefix = meta_in.get("prefix", "hiermap")
    keys = Keys(prefix, v)
    meta = {"source": str(src), "source_metadata": json.dumps(meta_in), "config": cfg.model_dump_json(),
            "runner": "services.offline", "scene_every": str(scene_every)}
    mapper = HierMapper(cfg)
    timed = None
    if mapper.verifier is not None:
        timed = mapper.verifier = _TimedVerifier(mapper.verifier)
    lat: list[float] = []
    rejected = 0
    verified = 0
    events: dict[str, int] = {}
    origin = frames[0].gt_pose if frames[0].gt_pose is not None else np.zeros(3)
    node_sum: dict[int, np.ndarray] = {}
    loops: list[tuple[int, int]] = []
    last = None
    with RecordingWriter(output_path, vehicle=v, metadata=meta, prefix=prefix) as rec:
        for i, frame in enumerate(frames):
            rec.write_frame(frame)
            t0 = time.perf_counter()
            try:
                out = mapper.step(frame)
            except FrameRejected as exc:
                rejected += 1
                log.warning("%s", exc)
                continue
            lat.append((time.perf_counter() - t0) * 1e3)
            st = frame.stamp_s
            if out.model is not None:
                rec.write_message(keys.eigen_model, m.EigenModel.from_core(out.model, vehicle=v), st)
            rec.write_message(keys.label, m.Label.from_core(out.label, vehicle=v), st)
            rec.write_message(keys.eigen_frame, m.EigenFrame.from_core(out.eigenframe, vehicle=v), st)
            rec.write_message(keys.belief, m.Belief.from_core(out.belief, vehicle=v), st)
            if out.verification is not None:
                rec.write_message(keys.verify, m.Verification.from_core(out.verification, vehicle=v), st)
                verified += int(out.verification.node_id >= 0)
            for e in out.loop_events:
                rec.write_message(keys.loop, m.LoopEvent.from_core(e, vehicle=v), st)
                events[e.kind] = events.get(e.kind, 0) + 1
                if e.kind == "confirmed":
                    loops.append((e.query_node, e.matched_node))
            xy = _compose(origin, out.label.odom_pose)[:2]
            acc = node_sum.setdefault(out.label.node_id, np.zeros(3))
            acc += (xy[0], xy[1], 1.0)
            last = out
            if (i + 1) % scene_every == 0 or i + 1 == len(frames):
                node_xy = {k: a[:2] / a[2] for k, a in node_sum.items()}
                rec.write_foxglove(f"/{v}/graph", "foxglove.SceneUpdate",
                                   scene_update(node_xy, out.belief, loops, st), st)
            if on_frame:
                on_frame(i + 1, len(frames))
        arr = np.array(lat) if lat else np.zeros(1)
        counters = {"frames": len(frames), "processed": len(lat), "verified": verified}
        if timed is not None:
            counters["verify_us_total"] = int(round(timed.total_s * 1e6))
        counters.update({f"loop_{k}": c for k, c in events.items()})
        diag = m.Diagnostics(
            vehicle=v, service=SERVICE, seq=int(frames[-1].seq), stamp_s=float(frames[-1].stamp_s),
            counters=counters,
            rejected={"frame": rejected} if rejected else {},
            latency_count=len(lat), latency_mean_ms=float(arr.mean()), latency_p50_ms=float(np.median(arr)),
            latency_p99_ms=float(np.percentile(arr, 99)), latency_max_ms=float(arr.max()),
        )
        rec.write_message(keys.diag, diag, float(frames[-1].stamp_s))
    return RunSummary(
        frames=len(frames), rejected=rejected,
        submaps=(last.label.submap_id + 1) if last else 0, nodes=(last.label.node_id + 1) if last else 0,
        loop_events=events, ms_per_frame=float(arr.mean()), output=str(output_path),
    )


def read_run(path: str | Path, *, vehicle: str | None = None) -> Any:
    """The recorded outputs of one vehicle in an MCAP (from `hiermap run` or the distributed
    recorder) as a `hiermap.eval.suite.RunOutputs`: frames, labels, beliefs, eigen models, loop
    events, verifications (empty when the run had verify disabled), the offline runner's ms/frame
    and its verify share (NaN when absent) and the effective config (metadata)."""
    from hiermap.eval.suite import RunOutputs
    from hiermap.pipeline import PipelineConfig
    from schemas.keys import Keys
    from schemas.recording import read_frames, read_messages, read_metadata

    meta = read_metadata(path).get("hiermap", {})
    frames = list(read_frames(path, vehicle=vehicle))
    v = vehicle or meta.get("vehicle", "ugv1")
    keys = Keys(meta.get("prefix", "hiermap"), v)
    wanted = [keys.label, keys.belief, keys.eigen_model, keys.loop, keys.verify, keys.diag]
    got: dict[str, list[Any]] = {k: [] for k in wanted}
    for key, _stamp, msg in read_messages(path, keys=wanted):
        got[key].append(msg)
    if not got[keys.label] or not got[keys.belief]:
        raise InputError(
            f"{path}: no {keys.label} / {keys.belief} messages; evaluate the OUTPUT of "
            f"`hiermap run REC.mcap -o OUT.mcap` (or a distributed recording), not the input recording"
        )
    by_seq = lambda msgs: sorted(msgs, key=lambda x: x.seq)  # noqa: E731
    ms = verify_ms = float("nan")
    for d in got[keys.diag]:
        if d.service == SERVICE and d.latency_count:
            ms = float(d.latency_mean_ms)
            if "verify_us_total" in d.counters:
                verify_ms = d.counters["verify_us_total"] / 1e3 / d.latency_count
    cfg = None
    if "config" in meta:
        try:
            cfg = PipelineConfig.model_validate_json(meta["config"])
        except Exception as exc:
            raise InputError(f"{path}: metadata 'config' is not a valid PipelineConfig ({exc})") from None
    return RunOutputs(
        frames=frames,
        labels=[x.to_core() for x in by_seq(got[keys.label])],
        beliefs=[x.to_core() for x in by_seq(got[keys.belief])],
        models=[x.to_core() for x in by_seq(got[keys.eigen_model])],
        loop_events=[x.to_core() for x in got[keys.loop]],
        ms_per_frame=ms,
        pipeline_cfg=cfg,
        verifications=[x.to_core() for x in by_seq(got[keys.verify])],
        verify_ms_per_frame=verify_ms,
    )
