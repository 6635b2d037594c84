"""LCAI service: keeps the submap configuration (thesis §4.2.1) and re-optimizes it with the image-aided
loop closing of §4 (`hiermap.lcai.optimize`: GA §4.3 + GVF snake §4.4) off the hot path.

Inputs `<p>/<v>/frame` + `<p>/<v>/label` (joined on seq); side inputs: the UAV images `<p>/uav/*/image`
(late joiners fetch the UAV service's cache) and the vehicle's `loop` events (history fetched on start).
At every submap shift it publishes the unoptimized chain on `<p>/<v>/map/config` (method "odometry"):
origins L̄(s) = dead-reckoned pose at each submap's first frame (anchored at the first frame's
gt_pose when the frame carries one, like GPS at the start; else at 0), x̄_s = ⊖L̄(s−1) ⊕ L̄(s), P_s of
§4.5.3. Each confirmed own loop event and each new image is a trigger (`services.lcai_worker`):
a worker (a thread + one child process) optimizes the chain of exactly the frames up to the
trigger's seq, coalescing triggers that arrive meanwhile. Optionally (`HIERMAP_LCAI_IDLE_S` = S > 0,
default 0 = off; the deployed fleet sets 2) a pause of the frame stream is a trigger too: no frame
for S seconds with frames not in a trigger yet gives a trigger at the last seq (coalesced with a
pending loop trigger into one run of everything consumed), so a
vehicle without own loop closures (e.g. UGV 2 of the fleet) is still registered to the image, and
the end of a run is optimized (docs/fleet.md, "Merged map"). The main loop
publishes the result (method "lcai", energy, version + 1) on `map/config` at seq = the trigger's
seq, preceded by the submap clouds on `map/cloud/<id>` (same version). Bad input (`LcaiError`) publishes the
unoptimized chain of the trigger's state and counts `lcai_fallbacks`. Queryable
`<p>/<v>/query/map` answers the latest optimized configuration (else the latest chain;
`?method=odometry` for the latest chain), with a JSON attachment naming version, seq, trigger
cause, image version and the last fallback reason.
"""

from __future__ import annotations

import bisect
import hashlib
import json
import logging
import os
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from hiermap.errors import ConfigError
from schemas import messages as m
from services import wire
from services.common import VehicleGuard
from services.journal import Output, query_params
from services.lcai_worker import Job, JobResult, LcaiWorker, ProcessRunner, Trigger, run_job
from services.settings import ServiceSettings
from services.stage import Input, StageLogic, StageRuntime

log = logging.getLogger(__name__)
CONFIG_ENV = "HIERMAP_LCAI_CONFIG"  # optional JSON/YAML: {"configuration": {...}, "lcai": {...}}
WORKER_ENV = "HIERMAP_LCAI_WORKER"  # "process" (default: a spawned child) or "thread"
IDLE_ENV = "HIERMAP_LCAI_IDLE_S"  # seconds without a frame before the stream's end is optimized; 0 = off


def load_lcai_configs(path: str | None) -> tuple[Any, Any]:
    """(ConfigurationConfig, LcaiConfig) from a JSON/YAML file, or the defaults when `path` is None."""
    from hiermap.lcai.config import ConfigurationConfig, LcaiConfig

    if not path:
        return ConfigurationConfig(), LcaiConfig()
    try:
        import yaml

        raw = yaml.safe_load(Path(path).read_text()) or {}
        return ConfigurationConfig(**raw.get("configuration", {})), LcaiConfig(**raw.get("lcai", {}))
    except Exception as exc:
        raise ConfigError(
            f"{CONFIG_ENV}={path!r}: {exc} (a file with 'configuration'/'lcai' sections)"
        ) from None


class LcaiStage(StageLogic):
    name = "lcai"
    batch_s = 0.1  # off the frame -> belief path: one wake-up per batch (services/stage.py)

    def __init__(self, settings: ServiceSettings, keys: Any):
        self.keys = keys
        self.vehicle = settings.vehicle
        self.history_max = settings.history_max
        self.cfg, self.lcai_cfg = load_lcai_configs(os.environ.get(CONFIG_ENV))
        self.guard = VehicleGuard(settings.vehicle)
        self.pose: np.ndarray | None = None
        self.submap_ids: list[int] = []
        self.origins: list[np.ndarray] = []
        self.version = 0
        self.latest: Any = None  # newest configuration published (any method)
        self.latest_chain: Any = None  # newest unoptimized chain (process)
        self.start_pose: np.ndarray | None = None
        self.latest_lcai: tuple[Any, dict[str, Any]] | None = None  # newest optimized one + its info
        self.last_reason = ""
        # trigger state (appended on the main thread, read by the worker under the lock)
        self._lock = threading.Lock()
        self.frames: list[Any] = []
        self.labels: list[Any] = []
        self.seqs: list[int] = []
        self.seq_to_submap: dict[int, int] = {}
        self.loops: list[tuple[int, int]] = []  # (event seq, matched submap), confirmed, own vehicle
        self._loop_keys: set[tuple[int, int]] = set()
        self._waiting_loops: list[int] = []
        self.images: dict[int, Any] = {}
        self.image_version = 0
        self._image_digest = ""
        self.last_seq = -1
        self._config_seq = -1  # newest seq journaled on map/config
        self._cloud_outs: dict[int, Output] = {}
        self.counts = {"triggers": 0, "published": 0, "fallbacks": 0, "loops_ignored": 0}
        self.last_ms = 0
        self.worker: LcaiWorker | None = None
        try:
            self.idle_s = float(os.environ.get(IDLE_ENV, "0"))
        except ValueError:
            raise ConfigError(f"{IDLE_ENV}={os.environ[IDLE_ENV]!r}: give seconds (0 = off)") from None
        self._last_frame_t = 0.0
        self._idle_seq = -1  # newest seq an idle trigger was submitted for

    @property
    def image(self) -> Any:
        return self.images.get(self.image_version)

    def inputs(self) -> dict[str, Input]:
        return {
            "frame": Input(self.keys.frame, m.Frame),
            "label": Input(self.keys.label, m.Label),
            "image": Input(self.keys.all_uav_images, m.GeoImage, joined=False, catch_up=False),
            "loop": Input(self.keys.loop, m.LoopEvent, joined=False, catch_up=True),
        }

    def outputs(self) -> dict[str, str]:
        return {"config": self.keys.map_config}

    def guard_for(self, stream: str) -> VehicleGuard | None:
        return self.guard if stream in ("frame", "label") else None  # images: a UAV's; loops: filtered

    # ---- the chain (hot path: cheap, in seq order) -----------------------------------------------
    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        from hiermap.lcai.configuration import synthetic_covariance
        from hiermap.se2 import compose_one, relative

        frame, label = parts["frame"], parts["label"]  # wire messages: to core only in make_job
        if self.pose is None:
            self.start_pose = None if frame.gt_pose is None else np.asarray(frame.gt_pose, float).copy()
            self.pose = np.zeros(3) if self.start_pose is None else self.start_pose.copy()
        else:
            self.pose = compose_one(self.pose, frame.odom_delta)
        with self._lock:
            self.frames.append(frame)
            self.labels.append(label)
            self.seqs.append(seq)
            self.seq_to_submap[seq] = int(label.submap_id)
            self.last_seq = seq
        self._last_frame_t = time.monotonic()
        self._release_loops()
        if self.submap_ids and label.submap_id == self.submap_ids[-1]:
            return []
        self.submap_ids.append(int(label.submap_id))
        self.origins.append(self.pose.copy())
        origins = np.array(self.origins)
        rel = relative(origins[:-1], origins[1:]) if len(origins) > 1 else np.zeros((0, 3))
        self.version += 1
        msg = m.SubmapConfiguration(
            vehicle=self.vehicle,
            seq=seq,
            version=self.version,
            submap_ids=np.array(self.submap_ids, np.int64),
            poses=origins,
            rel=rel.reshape(-1, 3),
            rel_cov=synthetic_covariance(rel, self.cfg).reshape(-1, 3, 3),
            loops=np.zeros((0, 2), np.int64),
            method="odometry",
        )
        self.latest = self.latest_chain = msg
        self._config_seq = max(self._config_seq, seq)
        return [("config", msg)]

    # ---- triggers ----------------------------------------------------------------------------------
    def on_side(self, stream: str, msg: Any) -> list[tuple[str, Any]]:
        if stream == "image":
            digest = hashlib.sha256(
                msg.data
                + np.asarray(msg.origin_xy_m, float).tobytes()
                + repr((msg.m_per_px, msg.rotation_rad)).encode()
            ).hexdigest()
            if digest == self._image_digest:
                return []  # the same image again (cache fetch + live sample)
            image = msg.to_core()
            self.image_version += 1
            self.images = {v: im for v, im in self.images.items() if v >= self.image_version - 2}
            self.images[self.image_version] = image
            self._image_digest = digest
            log.info("%s/lcai: image %d (%s) received", self.vehicle, self.image_version, msg.source)
            if self.last_seq >= 0:
                self._submit(Trigger(self.last_seq, self.image_version, "image"))
        elif stream == "loop":
            if msg.vehicle != self.vehicle or msg.kind != "confirmed" or msg.matched_vehicle:
                self.counts["loops_ignored"] += msg.kind == "confirmed"
                return []
            key = (int(msg.seq), int(msg.matched_submap))
            if key in self._loop_keys:
                return []
            with self._lock:
                self._loop_keys.add(key)
                self.loops.append(key)
            if key[0] <= self.last_seq:
                self._submit(Trigger(key[0], self.image_version, "loop"))
            else:
                self._waiting_loops.append(key[0])  # released once frame `seq` is consumed
        return []

    def _release_loops(self) -> None:
        while self._waiting_loops and self._waiting_loops[0] <= self.last_seq:
            self._submit(Trigger(self._waiting_loops.pop(0), self.image_version, "loop"))

    def _submit(self, trigger: Trigger) -> None:
        if trigger.image_version == 0 or self.worker is None:
            return  # no image yet: the image's own trigger will include this loop
        self.counts["triggers"] += 1
        self.worker.submit(trigger)

    def make_job(self, trigger: Trigger) -> Job | None:
        """The exact state of `trigger` (called on the worker thread)."""
        with self._lock:
            k = bisect.bisect_right(self.seqs, trigger.seq)
            wire_frames, wire_labels = self.frames[:k], self.labels[:k]
            pairs = set()
            for loop_seq, a in self.loops:
                b = self.seq_to_submap.get(loop_seq)
                if loop_seq <= trigger.seq and b is not None and a >= 0 and b > a + 1:
                    pairs.add((a, b))
            image = self.images.get(trigger.image_version)
        if not wire_frames or image is None:
            return None
        frames = [f.to_core() for f in wire_frames]  # immutable messages: converted outside the lock
        labels = [lb.to_core() for lb in wire_labels]
        loops = np.array(sorted(pairs), np.int64).reshape(-1, 2)
        return Job(trigger, frames, labels, loops, image, self.start_pose)

    # ---- publishing results (main thread) ------------------------------------------------------------
    def _publish_result(self, runtime: StageRuntime, res: JobResult) -> None:
        self.last_ms = int(res.seconds * 1e3)
        if res.reason:
            self.counts["fallbacks"] += 1
            self.last_reason = res.reason
            log.warning(
                "%s/lcai: trigger %s not optimized, publishing the unoptimized chain: %s",
                self.vehicle,
                res.trigger,
                res.reason,
            )
        if res.config is None:
            return
        assert runtime.session is not None
        seq = res.trigger.seq
        journal_seq = max(seq, self._config_seq)  # the key's journal only grows; msg.seq names the state
        self.version += 1
        conf = replace(res.config, version=self.version, vehicle=self.vehicle)
        for sid, cloud in zip(np.asarray(conf.submap_ids).tolist(), res.clouds, strict=True):
            out = self._cloud_outs.get(sid)
            if out is None:
                out = self._cloud_outs[sid] = Output(
                    runtime.session, self.keys.map_cloud(sid), self.history_max
                )
            cmsg = m.SubmapCloud.from_core(
                cloud, submap_id=sid, vehicle=self.vehicle, seq=seq, version=self.version
            )
            out.put(journal_seq, *wire.encode(cmsg))
        msg = m.SubmapConfiguration.from_core(conf, vehicle=self.vehicle, seq=seq)
        info = {
            "version": self.version,
            "seq": seq,
            "method": msg.method,
            "trigger": res.trigger.cause,
            "image_version": res.trigger.image_version,
            "loops_requested": res.loops_requested,
            "seconds": round(res.seconds, 3),
            "reason": res.reason,
        }
        self.latest = msg
        if not res.reason:  # answerable before it is published: a subscriber may query at once
            self.latest_lcai = (msg, info)  # one reference: the query thread never sees a torn pair
        runtime.outputs["config"].put(journal_seq, *wire.encode(msg))
        self._config_seq = journal_seq
        self.counts["published"] += 1
        log.info("%s/lcai: published %s", self.vehicle, json.dumps(info))

    # ---- runtime hooks ---------------------------------------------------------------------------------
    def setup(self, runtime: StageRuntime) -> None:
        assert runtime.session is not None
        s = runtime.session
        if os.environ.get(WORKER_ENV, "process") == "thread":
            run: Any = lambda job: run_job(job, self.cfg, self.lcai_cfg)  # noqa: E731
        else:
            run = ProcessRunner(self.cfg, self.lcai_cfg)
        self.worker = LcaiWorker(self.make_job, run)
        self._q = s.declare_queryable(self.keys.query_map, self._on_map_query, complete=True)
        for reply in s.get(self.keys.all_uav_images, timeout=2.0):  # the UAV's cached image, if any
            if reply.ok is not None:
                runtime.inbox.put(("image", reply.ok.payload.to_bytes(), str(reply.ok.encoding), None, 0.0))

    def idle(self, runtime: StageRuntime) -> None:
        if (self.idle_s > 0 and self.image_version and self.last_seq > self._idle_seq
                and time.monotonic() - self._last_frame_t >= self.idle_s):
            self._idle_seq = self.last_seq  # the stream paused: optimize everything up to here
            self._submit(Trigger(self.last_seq, self.image_version, "idle"))
        if self.worker is not None:
            while not self.worker.results.empty():
                self._publish_result(runtime, self.worker.results.get_nowait())
        w = self.worker.coalescer if self.worker is not None else None
        runtime.diag.extra.update(
            submaps=len(self.submap_ids),
            has_image=int(self.image is not None),
            image_version=self.image_version,
            loops=len(self.loops),
            lcai={
                **self.counts,
                "runs": w.runs if w else 0,
                "coalesced": w.coalesced if w else 0,
                "busy": int(not w.idle) if w else 0,
                "errors": self.worker.errors if self.worker else 0,
                "last_ms": self.last_ms,
                "last_version": int(self.latest_lcai[1]["version"]) if self.latest_lcai else -1,
                "last_seq": int(self.latest_lcai[1]["seq"]) if self.latest_lcai else -1,
            },
        )

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()

    def _on_map_query(self, query: zenoh.Query) -> None:
        want_chain = query_params(query).get("method") == "odometry"
        lcai, chain = self.latest_lcai, self.latest_chain
        if want_chain or lcai is None:
            msg, info = chain, None
        else:
            msg, info = lcai
        if msg is None:
            query.reply_err(f"{self.vehicle}: no submap yet")
            return
        info = dict(info or {"version": int(msg.version), "seq": int(msg.seq), "method": msg.method})
        info["last_reason"] = self.last_reason
        payload, encoding = wire.encode(msg)
        query.reply(self.keys.query_map, payload, encoding=encoding, attachment=json.dumps(info).encode())
