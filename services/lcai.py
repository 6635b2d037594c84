"""LCAI service: keeps the submap configuration (thesis §4.2.1) and serves it; the optimizer of §4
(`hiermap.lcai`, image-aided loop closing) plugs in here.

Inputs `<p>/<v>/frame` + `<p>/<v>/label` (joined on seq), and, as side inputs, the UAV images
`<p>/uav/*/image` (latest kept; late joiners fetch it from the UAV service's cache) and loop events.
At every submap shift it publishes the unoptimized chain on `<p>/<v>/map/config`: origins L̄(s) =
dead-reckoned pose at each submap's first frame, x̄_s = ⊖L̄(s−1) ⊕ L̄(s), P_s of §4.5.3 — the same
functions `hiermap.lcai.configuration` uses offline. Queryable `<p>/<v>/query/map` answers the
current configuration.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import zenoh

from schemas import messages as m
from services import wire
from services.common import VehicleGuard
from services.settings import ServiceSettings
from services.stage import Input, StageLogic, StageRuntime


class LcaiStage(StageLogic):
    name = "lcai"

    def __init__(self, settings: ServiceSettings, keys: Any):
        from hiermap.lcai.config import ConfigurationConfig

        self.keys = keys
        self.vehicle = settings.vehicle
        self.cfg = ConfigurationConfig()
        self.guard = VehicleGuard(settings.vehicle)
        self.pose: np.ndarray | None = None
        self.submap_ids: list[int] = []
        self.origins: list[np.ndarray] = []
        self.version = 0
        self.latest: Any = None
        self.image: Any = None
        self.loops: list[Any] = []

    def inputs(self) -> dict[str, Input]:
        return {
            "frame": Input(self.keys.frame, m.Frame),
            "label": Input(self.keys.label, m.Label),
            "image": Input(self.keys.all_uav_images, m.GeoImage, joined=False, catch_up=False),
            "loop": Input(self.keys.loop, m.LoopEvent, joined=False, catch_up=False),
        }

    def outputs(self) -> dict[str, str]:
        return {"config": self.keys.map_config}

    def validate(self, stream: str, msg: Any) -> None:
        if stream in ("frame", "label"):
            self.guard.check(stream, msg)

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        from hiermap.lcai.configuration import synthetic_covariance
        from hiermap.lcai.poses import compose, relative

        frame, label = parts["frame"], parts["label"]
        self.pose = (
            np.zeros(3) if self.pose is None else compose(self.pose, np.asarray(frame.odom_delta, float))
        )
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
        self.latest = msg
        return [("config", msg)]

    def on_side(self, stream: str, msg: Any) -> list[tuple[str, Any]]:
        if stream == "image":
            self.image = msg
        elif stream == "loop" and msg.vehicle == self.vehicle:
            self.loops.append(msg)
        return []

    def setup(self, runtime: StageRuntime) -> None:
        assert runtime.session is not None
        s = runtime.session
        self._q = s.declare_queryable(self.keys.query_map, self._on_map_query, complete=True)
        for reply in s.get(self.keys.all_uav_images, timeout=2.0):  # the UAV's cached image, if any
            if reply.ok is not None:
                runtime.inbox.put(("image", reply.ok.payload.to_bytes(), str(reply.ok.encoding), None, 0.0))

    def idle(self, runtime: StageRuntime) -> None:
        runtime.diag.extra.update(
            submaps=len(self.submap_ids), has_image=int(self.image is not None), loops=len(self.loops)
        )

    def _on_map_query(self, query: zenoh.Query) -> None:
        if self.latest is None:
            query.reply_err(f"{self.vehicle}: no submap yet")
            return
        payload, encoding = wire.encode(self.latest)
        query.reply(self.keys.query_map, payload, encoding=encoding)
