"""Cross-vehicle relocalization service: vehicle V localizes in PEER's published map (hiermap.fleet).

Inputs: V's `<p>/V/frame` + `<p>/V/label` (joined on seq), and as side inputs PEER's
`<p>/PEER/frame` (its scans, for the geometric verification of the cross claims; only subscribed
when `verify.enabled`), `<p>/PEER/label` and `<p>/PEER/eigen/model`. Every input is caught up from
its producer's history at start (`StageRuntime._catch_up`: side inputs with `catch_up=True` too, in
this order: PEER's frames, then its labels, which pair them up by seq in the localizer's scan store
exactly as the offline run feeds them), so a crossloc started late, or restarted, first rebuilds
PEER's map state (all scans and labels, every model; the localizer keeps the newest) and then V's
frames — late-joiner safe. Outputs: cross loop events on V's own `<p>/V/loop`
with `matched_vehicle=PEER` (the bayes stage of V publishes its own loops there with
`matched_vehicle=""`), the cross belief (node ids of PEER) on `<p>/V/cross/PEER/belief` and, with
`verify.enabled`, each frame's cross verification on `<p>/V/cross/PEER/verify` (`Verification`:
node / submap ids and `matched_seq` are PEER's, `T_matched_scan` is V's scan in that PEER frame's
sensor frame: the relative pose a joint optimizer of the two maps needs).
Queryable `<p>/V/cross/PEER/query/node`: V's current place in PEER's map.

PEER's map state and V's frames arrive independently, so which map version a frame sees depends on
the timing of the two vehicles (the offline `hiermap eval-fleet --timing live` models this by stamps).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import zenoh
from pydantic import Field, field_validator

from schemas import messages as m
from services import wire
from services.common import VehicleGuard, load_pipeline_config
from services.settings import NAME_HELP, ServiceSettings, is_key_chunk
from services.stage import Input, StageLogic, StageRuntime

log = logging.getLogger(__name__)


class CrossLocSettings(ServiceSettings):
    """crossloc settings: the peer whose map is used and the localizer's config file."""

    peer: str = Field("ugv1", description="Vehicle whose published map this vehicle relocalizes in.")
    crossloc_config: str | None = Field(None, description="CrossLocConfig file (YAML/JSON).")

    @field_validator("peer")
    @classmethod
    def _peer_chunk(cls, value: str) -> str:
        if not is_key_chunk(value):
            raise ValueError(f"{value!r} is not a key chunk ({NAME_HELP})")
        return value


def load_crossloc_config(path: str | None) -> Any:
    from hiermap.errors import ConfigError
    from hiermap.fleet import CrossLocConfig

    if not path:
        return CrossLocConfig()
    try:
        with open(path) as fh:
            text = fh.read()
        if path.endswith((".yaml", ".yml")):
            import yaml

            return CrossLocConfig.model_validate(yaml.safe_load(text) or {})
        return CrossLocConfig.model_validate_json(text)
    except OSError as exc:
        raise ConfigError(f"crossloc config {path!r}: {exc.strerror} (pass --crossloc-config FILE)") from None
    except Exception as exc:
        raise ConfigError(f"crossloc config {path!r} is invalid: {exc}") from None


def cross_key(keys: Any, peer: str, suffix: str) -> str:
    """`<p>/<v>/cross/<peer>/<suffix>` (belief, query/node)."""
    return f"{keys.base}/cross/{peer}/{suffix}"


class CrossLocStage(StageLogic):
    name = "crossloc"

    def __init__(self, settings: CrossLocSettings, keys: Any):
        from hiermap.errors import ConfigError
        from hiermap.fleet import CrossVehicleLocalizer
        from schemas.keys import Keys

        if settings.peer == settings.vehicle:
            raise ConfigError(f"setting peer={settings.peer!r} equals vehicle; the peer is ANOTHER vehicle "
                              "(CLI --peer or env HIERMAP_PEER)")
        self.keys = keys
        self.vehicle = settings.vehicle
        self.peer = settings.peer
        self.peer_keys = Keys(settings.prefix, settings.peer)
        pc = load_pipeline_config(settings.pipeline_config)
        cfg = load_crossloc_config(settings.crossloc_config)
        self.verify = bool(cfg.verify.enabled)
        self.localizer = CrossVehicleLocalizer(cfg, pc.eigenspace, pc.alignment)
        self.guard = VehicleGuard(settings.vehicle)
        self.peer_guard = VehicleGuard(settings.peer)
        self.latest: Any = None
        self.n_loops: dict[str, int] = {"opened": 0, "confirmed": 0, "rejected": 0}
        self.peer_counts = {"peer_frames": 0, "peer_labels": 0, "peer_models": 0, "relocalized": 0,
                            "verified": 0}

    def inputs(self) -> dict[str, Input]:
        peer_frame = {"peer_frame": Input(self.peer_keys.frame, m.Frame, joined=False)} if self.verify else {}
        return {
            "frame": Input(self.keys.frame, m.Frame),
            "label": Input(self.keys.label, m.Label),
            **peer_frame,  # before the labels: the catch-up feeds the streams in this order
            "peer_label": Input(self.peer_keys.label, m.Label, joined=False),
            "peer_model": Input(self.peer_keys.eigen_model, m.EigenModel, joined=False),
        }

    def outputs(self) -> dict[str, str]:
        out = {"loop": self.keys.loop, "belief": cross_key(self.keys, self.peer, "belief")}
        if self.verify:  # the cross claim's registration: ugv2's scan in the matched peer frame
            out["verify"] = cross_key(self.keys, self.peer, "verify")
        return out

    def guard_for(self, stream: str) -> VehicleGuard | None:
        return self.peer_guard if stream.startswith("peer_") else self.guard

    def on_side(self, stream: str, msg: Any) -> list[tuple[str, Any]]:
        if stream == "peer_frame":
            self.localizer.add_foreign_frame(self.peer, msg.to_core())
            self.peer_counts["peer_frames"] += 1
        elif stream == "peer_label":
            self.localizer.add_foreign_label(self.peer, msg.to_core())
            self.peer_counts["peer_labels"] += 1
        else:
            self.localizer.update_foreign_map(self.peer, msg.to_core())
            self.peer_counts["peer_models"] += 1
        return []

    def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
        belief, events = self.localizer.step(parts["frame"].to_core(), parts["label"].to_core())
        out: list[tuple[str, Any]] = [("loop", m.LoopEvent.from_core(e, vehicle=self.vehicle))
                                      for e in events]
        for e in events:
            self.n_loops[e.kind] += 1
        msg = m.Belief.from_core(belief, vehicle=self.vehicle)
        self.peer_counts["relocalized"] += int(belief.relocalized)
        ver = self.localizer.last_verification
        self.peer_counts["verified"] += int(ver is not None and ver.node_id >= 0
                                            and ver.score >= self.localizer.cfg.verified_min_score)
        self.latest = msg
        out.append(("belief", msg))
        if ver is not None:
            out.append(("verify", m.Verification.from_core(ver, vehicle=self.vehicle)))
        return out

    def setup(self, runtime: StageRuntime) -> None:
        assert runtime.session is not None
        self._q = runtime.session.declare_queryable(cross_key(self.keys, self.peer, "query/node"),
                                                    self._on_node_query, complete=True)
        runtime.diag.extra["cross_loops"] = self.n_loops

    def idle(self, runtime: StageRuntime) -> None:
        runtime.diag.extra.update(self.peer_counts)
        fm = self.localizer.foreign
        runtime.diag.extra["peer_nodes"] = 0 if fm is None else fm.n_nodes

    def _on_node_query(self, query: zenoh.Query) -> None:
        b = self.latest
        if b is None:
            query.reply_err(f"{self.vehicle}: no frame localized in {self.peer}'s map yet")
            return
        reply = m.NodeQueryReply(vehicle=self.vehicle, seq=b.seq, stamp_s=time.time(), node_id=b.node_id,
                                 submap_id=b.submap_id, prob=b.prob, relocalized=b.relocalized)
        payload, encoding = wire.encode(reply)
        query.reply(cross_key(self.keys, self.peer, "query/node"), payload, encoding=encoding)


def fleet_map(prefix: str, connect: str | None, timeout_s: float = 5.0) -> dict[str, Any]:
    """Ask every vehicle's query/node, query/map, cross/*/query/node, loop history and diag; merge
    (see hiermap.fleet.merged). Per vehicle also `map_seq`/`map_trigger` (the state its map
    configuration describes) and, once its ingest reported the replay done, `last_frame_seq`.
    `connect` None: the endpoints of $ZENOH_CONFIG (else the loopback default)."""
    from hiermap.fleet.merged import merge_configurations
    from schemas.keys import split_key
    from services.session import open_session, zenoh_config

    vehicles: dict[str, dict[str, Any]] = {}
    configs = []
    cross_loops = []
    with open_session(zenoh_config(connect=connect)) as s:
        def ask(sel: str, cls: Any) -> list[tuple[str, Any, Any]]:
            out = []
            for reply in s.get(sel, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE):
                if reply.ok is None:
                    continue
                try:
                    out.append((str(reply.ok.key_expr),
                                wire.decode(reply.ok.payload.to_bytes(), str(reply.ok.encoding), cls),
                                reply.ok.attachment))
                except Exception as exc:  # a bad reply must not hide the others
                    log.warning("fleet-map: undecodable reply on %s: %s", reply.ok.key_expr, exc)
            return out

        for key, msg, _ in ask(f"{prefix}/*/query/node", m.NodeQueryReply):
            vehicles.setdefault(split_key(key, prefix)[0], {})["node"] = _node(msg)
        for key, msg, _ in ask(f"{prefix}/*/cross/*/query/node", m.NodeQueryReply):
            v, suffix = split_key(key, prefix)  # suffix: cross/<peer>/query/node
            vehicles.setdefault(v, {}).setdefault("cross", {})[suffix.split("/")[1]] = _node(msg)
        for _key, msg, att in ask(f"{prefix}/*/query/map", m.SubmapConfiguration):
            configs.append(msg.to_core())
            trigger = _attachment(att).get("trigger", "")
            vehicles.setdefault(msg.vehicle, {}).update(map_seq=int(msg.seq), map_trigger=trigger)
        for _key, msg, _ in ask(f"{prefix}/*/loop?from=0", m.LoopEvent):
            if getattr(msg, "matched_vehicle", ""):
                cross_loops.append({"vehicle": msg.vehicle, "seq": msg.seq, "kind": msg.kind,
                                    "query_node": msg.query_node, "matched_vehicle": msg.matched_vehicle,
                                    "matched_node": msg.matched_node, "matched_submap": msg.matched_submap,
                                    "confidence": msg.confidence})
        for _key, msg, _ in ask(f"{prefix}/*/diag", m.Diagnostics):
            if msg.service == "ingest" and msg.counters.get("done") == 1 and msg.vehicle in vehicles:
                vehicles[msg.vehicle]["last_frame_seq"] = int(msg.counters["last_frame_seq"])
    merged = merge_configurations(configs)
    for v, info in vehicles.items():
        info.update(merged["vehicles"].get(v, {}))
    merged["vehicles"] = vehicles
    merged["cross_loops"] = [c for c in cross_loops if c["kind"] == "confirmed"]
    return merged


def _attachment(att: Any) -> dict[str, Any]:
    import json

    try:
        return json.loads(att.to_bytes()) if att is not None else {}
    except ValueError:
        return {}


def _node(msg: Any) -> dict[str, Any]:
    return {"seq": msg.seq, "node_id": msg.node_id, "submap_id": msg.submap_id, "prob": msg.prob,
            "relocalized": msg.relocalized}


@dataclass(frozen=True)
class FleetExpectation:
    """What an operator expects of the merged map (`hiermap fleet-map --vehicles ... --wait S`).

    vehicles: each answers `hiermap query node` and query/map; cross: (vehicle, peer) pairs, each with
    a confirmed cross loop naming a submap of the peer's map; common_frame: every vehicle's map is
    registered to the UAV image; done: each vehicle's replay is done, its node and map describe its
    last frame (the map: with common_frame)."""

    vehicles: tuple[str, ...] = ()
    cross: tuple[tuple[str, str], ...] = ()
    common_frame: bool = False
    done: bool = False


def unmet(merged: dict[str, Any], expect: FleetExpectation, nodes: dict[str, Any]) -> list[str]:
    """The expectations `merged` (fleet_map) and `nodes` ({vehicle: query_node reply or error text})
    do not meet yet, one sentence each (empty: all met)."""
    out = []
    vs = merged["vehicles"]
    for v in expect.vehicles:
        info = vs.get(v, {})
        node = nodes.get(v)
        if isinstance(node, str) or node is None:
            out.append(f"{v}: `hiermap query node` did not answer ({node or 'not asked'})")
        if "method" not in info:
            out.append(f"{v}: no submap configuration on query/map")
        last = info.get("last_frame_seq")
        if expect.done and last is None:
            out.append(f"{v}: replay not done (no ingest diag with done=1)")
        elif expect.done and not isinstance(node, str) and node is not None and node.seq < last:
            out.append(f"{v}: node answer at seq {node.seq}, replay ends at {last}")
        if expect.common_frame and info.get("frame") != "image":
            out.append(f"{v}: map not in the image frame (method {info.get('method', '-')!r})")
        elif expect.common_frame and expect.done and last is not None and info.get("map_seq", -1) < last:
            out.append(f"{v}: image-registered map at seq {info.get('map_seq')}, replay ends at {last}")
    for v, peer in expect.cross:
        peer_submaps = {r["submap_id"] for r in merged["submaps"] if r["vehicle"] == peer}
        hits = [c for c in merged["cross_loops"] if c["vehicle"] == v and c["matched_vehicle"] == peer]
        if not any(c["matched_submap"] in peer_submaps for c in hits):
            out.append(f"{v}: no confirmed cross loop naming a submap of {peer}'s map ({len(hits)} seen)")
    if expect.common_frame and not merged["common_frame"]:
        out.append("the merged map is not in one common (image) frame")
    return out


def wait_fleet_map(prefix: str, connect: str | None, expect: FleetExpectation, wait_s: float,
                   timeout_s: float = 5.0) -> tuple[dict[str, Any], list[str]]:
    """Ask (`fleet_map` + `hiermap query node` per expected vehicle) until every expectation holds or
    `wait_s` has passed; returns the last merged map (with "nodes") and what is still unmet."""
    from services.observe import NotAvailable, query_node

    deadline = time.monotonic() + wait_s
    while True:
        merged = fleet_map(prefix, connect, timeout_s)
        nodes: dict[str, Any] = {}
        for v in expect.vehicles:
            try:
                nodes[v] = query_node(v, prefix, connect, timeout_s)
            except NotAvailable as exc:
                nodes[v] = str(exc)
        missing = unmet(merged, expect, nodes)
        merged["nodes"] = {v: n if isinstance(n, str) else _node(n) for v, n in nodes.items()}
        if not missing or time.monotonic() >= deadline:
            return merged, missing
        time.sleep(1.0)  # polling interval of the operator's wait (bounded by wait_s), not a synchronization
