"""The hiermap wire messages: one class per row of the dataflow table (architecture.md).

Every message carries `vehicle` (the owner: a UGV, or the UAV for images) and `seq` (the frame
sequence number it belongs to; state messages carry the seq at which they were produced). Each has a
versioned schema id (`Frame.SCHEMA_ID == "hiermap.Frame/1"`) and converts to and from the core
dataclasses of `hiermap.types` with `from_core(obj, ...)` / `to_core()`. Field names carry units and
frames; array shapes are declared with `Arr` (see `schemas.fields`) and enforced by construction and
by the codec. Validation rules are listed in docs/wire.md.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from hiermap import types as core
from schemas.base import WireMessage
from schemas.fields import Arr, Name, NonFinite

MAX_BEAMS = 8192
MAX_TOPK = 64
MAX_SUBMAPS = 100_000
MAX_EIGEN_DIM = 256
MAX_CLOUD_POINTS = 2_000_000
MAX_IMAGE_BYTES = 32 * 2**20
PROB_TOL = 1e-6  # probabilities may exceed 1 by float rounding, never by more

VehicleName = Annotated[str, Name()]
Seq = Annotated[int, Field(ge=0)]
NodeId = Annotated[int, Field(ge=core.NO_NODE)]
Prob = Annotated[float, Field(ge=0.0, le=1.0 + PROB_TOL)]


def _f64(x: Any) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


def _i64(x: Any) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.int64)


class Frame(WireMessage):
    """A laser scan plus its odometry increment (+ ground-truth pose when the source has one).

    ranges_m (d,) float32 in metres: finite values >= 0 or +inf ("no return"); NaN is rejected (an
    importer maps sensor error codes to 0 or +inf). odom_delta (3,) float64 (dx_m, dy_m, dtheta_rad)
    in the previous body frame; gt_pose (3,) float64 world pose or None.
    """

    SCHEMA = "hiermap.Frame"
    VERSION = 1
    DIM_CAPS = {"d": MAX_BEAMS}

    vehicle: VehicleName
    seq: Seq
    stamp_s: float
    ranges_m: Annotated[np.ndarray, Arr("float32", ("d",), inf=True, ge=0.0)]
    angle_min_rad: float
    angle_increment_rad: float
    max_range_m: Annotated[float, Field(ge=0.0)]
    odom_delta: Annotated[np.ndarray, Arr("float64", (3,))]
    gt_pose: Annotated[np.ndarray | None, Arr("float64", (3,), optional=True)] = None

    @classmethod
    def cross_check(cls, values: dict[str, Any], dims: dict[str, int], err: type[Exception]) -> None:
        if dims["d"] == 0:
            raise err("Frame.ranges_m: empty scan (0 beams)")
        if values["angle_increment_rad"] == 0.0:
            raise err("Frame.angle_increment_rad: 0.0 (beams would all share one bearing)")

    @classmethod
    def from_core(cls, frame: core.Frame, *, vehicle: str = "ugv1") -> Frame:
        return cls(
            vehicle=vehicle,
            seq=frame.seq,
            stamp_s=frame.stamp_s,
            ranges_m=np.ascontiguousarray(frame.ranges_m, dtype=np.float32),
            angle_min_rad=frame.angle_min_rad,
            angle_increment_rad=frame.angle_increment_rad,
            max_range_m=frame.max_range_m,
            odom_delta=_f64(frame.odom_delta),
            gt_pose=None if frame.gt_pose is None else _f64(frame.gt_pose),
        )

    def to_core(self) -> core.Frame:
        return core.Frame(
            seq=self.seq,
            stamp_s=self.stamp_s,
            ranges_m=self.ranges_m,
            angle_min_rad=self.angle_min_rad,
            angle_increment_rad=self.angle_increment_rad,
            max_range_m=self.max_range_m,
            odom_delta=self.odom_delta,
            gt_pose=self.gt_pose,
        )


class Label(WireMessage):
    """Segmentation of one frame (§3.3.1–3.3.2): submap/node ids, shift flags and reason, δ_app, δ_s.
    delta_app / delta_heading_rad may be NaN (undefined on the first frame)."""

    SCHEMA = "hiermap.Label"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    submap_id: Annotated[int, Field(ge=0)]
    node_id: Annotated[int, Field(ge=0)]
    submap_shift: bool
    node_shift: bool
    shift_reason: Literal["start", "heading", "appearance", "node", ""]
    delta_app: Annotated[float, NonFinite(nan=True)]
    delta_heading_rad: Annotated[float, NonFinite(nan=True)]
    travelled_m: Annotated[float, Field(ge=0.0)]
    odom_pose: Annotated[np.ndarray, Arr("float64", (3,))]

    @classmethod
    def from_core(cls, label: core.Label, *, vehicle: str = "ugv1") -> Label:
        return cls(
            vehicle=vehicle,
            seq=label.seq,
            submap_id=label.submap_id,
            node_id=label.node_id,
            submap_shift=bool(label.submap_shift),
            node_shift=bool(label.node_shift),
            shift_reason=label.shift_reason,
            delta_app=float(label.delta_app),
            delta_heading_rad=float(label.delta_heading_rad),
            travelled_m=float(label.travelled_m),
            odom_pose=_f64(label.odom_pose),
        )

    def to_core(self) -> core.Label:
        return core.Label(
            seq=self.seq,
            submap_id=self.submap_id,
            node_id=self.node_id,
            submap_shift=self.submap_shift,
            node_shift=self.node_shift,
            shift_reason=self.shift_reason,
            delta_app=self.delta_app,
            delta_heading_rad=self.delta_heading_rad,
            travelled_m=self.travelled_m,
            odom_pose=self.odom_pose,
        )


class EigenFrame(WireMessage):
    """W_t = U^T (s - Psi) of one frame (eq 3.12-3.13), w (lambda,) float64, and the model version
    used (-1: no model yet, w empty)."""

    SCHEMA = "hiermap.EigenFrame"
    VERSION = 1
    DIM_CAPS = {"lam": MAX_EIGEN_DIM}

    vehicle: VehicleName
    seq: Seq
    model_version: Annotated[int, Field(ge=-1)]
    w: Annotated[np.ndarray, Arr("float64", ("lam",))]

    @classmethod
    def from_core(cls, ef: core.EigenFrame, *, vehicle: str = "ugv1") -> EigenFrame:
        return cls(vehicle=vehicle, seq=ef.seq, model_version=ef.model_version, w=_f64(ef.w))

    def to_core(self) -> core.EigenFrame:
        return core.EigenFrame(seq=self.seq, model_version=self.model_version, w=self.w)


class EigenModel(WireMessage):
    """The eigenspace after a rebuild (§3.4, §3.6.7): mean (d,), basis (d, lam), and the Gaussians of
    the completed submaps: ids (n,), means (n, lam), spreads (n,) >= 0, counts (n,) >= 0; eigenvalues
    (lam,) >= 0 (variances along U's columns, for the T^0 background model) or None."""

    SCHEMA = "hiermap.EigenModel"
    VERSION = 1
    DIM_CAPS = {"d": MAX_BEAMS, "lam": MAX_EIGEN_DIM, "n": MAX_SUBMAPS}

    vehicle: VehicleName
    seq: Seq
    version: Annotated[int, Field(ge=0)]
    mean: Annotated[np.ndarray, Arr("float64", ("d",))]
    basis: Annotated[np.ndarray, Arr("float64", ("d", "lam"))]
    submap_ids: Annotated[np.ndarray, Arr("int64", ("n",), ge=0)]
    submap_means: Annotated[np.ndarray, Arr("float64", ("n", "lam"))]
    submap_spreads: Annotated[np.ndarray, Arr("float64", ("n",), ge=0.0)]
    submap_counts: Annotated[np.ndarray, Arr("int64", ("n",), ge=0)]
    eigenvalues: Annotated[np.ndarray | None, Arr("float64", ("lam",), ge=0.0, optional=True)] = None

    @classmethod
    def from_core(cls, m: core.EigenModel, *, vehicle: str = "ugv1") -> EigenModel:
        return cls(
            vehicle=m.vehicle or vehicle,
            seq=m.seq,
            version=m.version,
            mean=_f64(m.mean),
            basis=_f64(m.basis),
            submap_ids=_i64(m.submap_ids),
            submap_means=_f64(m.submap_means),
            submap_spreads=_f64(m.submap_spreads),
            submap_counts=_i64(m.submap_counts),
            eigenvalues=None if getattr(m, "eigenvalues", None) is None else _f64(m.eigenvalues),
        )

    def to_core(self) -> core.EigenModel:
        return core.EigenModel(
            version=self.version,
            seq=self.seq,
            mean=self.mean,
            basis=self.basis,
            submap_ids=self.submap_ids,
            submap_means=self.submap_means,
            submap_spreads=self.submap_spreads,
            submap_counts=self.submap_counts,
            vehicle=self.vehicle,
            eigenvalues=self.eigenvalues,
        )


class Belief(WireMessage):
    """Per-frame output of the topological Bayes filter (§3.5): MAP node and its posterior, the mass
    of T^0 (unmapped), the top-k mapped alternatives (topk_node_ids (k,), topk_probs (k,), k <= 64)
    and the loop-hypothesis state."""

    SCHEMA = "hiermap.Belief"
    VERSION = 1
    DIM_CAPS = {"k": MAX_TOPK}

    vehicle: VehicleName
    seq: Seq
    node_id: NodeId
    submap_id: NodeId
    prob: Prob
    p_unmapped: Prob
    relocalized: bool
    topk_node_ids: Annotated[np.ndarray, Arr("int64", ("k",), ge=0)]
    topk_probs: Annotated[np.ndarray, Arr("float64", ("k",), ge=0.0, le=1.0 + PROB_TOL)]
    hypothesis: Literal["none", "open", "confirmed", "rejected"] = "none"
    hypothesis_node: NodeId = core.NO_NODE
    confidence: float = 0.0

    @classmethod
    def from_core(cls, b: core.Belief, *, vehicle: str = "ugv1") -> Belief:
        return cls(
            vehicle=vehicle,
            seq=b.seq,
            node_id=b.node_id,
            submap_id=b.submap_id,
            prob=float(b.prob),
            p_unmapped=float(b.p_unmapped),
            relocalized=bool(b.relocalized),
            topk_node_ids=np.array([p.node_id for p in b.topk], dtype=np.int64),
            topk_probs=np.array([p.prob for p in b.topk], dtype=np.float64),
            hypothesis=b.hypothesis,
            hypothesis_node=b.hypothesis_node,
            confidence=float(b.confidence),
        )

    def to_core(self) -> core.Belief:
        pairs = zip(self.topk_node_ids.tolist(), self.topk_probs.tolist(), strict=True)
        topk = tuple(core.NodeProb(n, p) for n, p in pairs)
        return core.Belief(
            seq=self.seq,
            node_id=self.node_id,
            submap_id=self.submap_id,
            prob=self.prob,
            p_unmapped=self.p_unmapped,
            relocalized=self.relocalized,
            topk=topk,
            hypothesis=self.hypothesis,
            hypothesis_node=self.hypothesis_node,
            confidence=self.confidence,
        )


class LoopEvent(WireMessage):
    """A loop-closure hypothesis event (§3.6.6): opened / confirmed / rejected."""

    SCHEMA = "hiermap.LoopEvent"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    kind: Literal["opened", "confirmed", "rejected"]
    query_node: NodeId
    matched_node: NodeId
    matched_submap: NodeId
    confidence: float
    matched_vehicle: Annotated[str, Name(allow_empty=True)] = ""

    @classmethod
    def from_core(cls, e: core.LoopEvent, *, vehicle: str = "ugv1") -> LoopEvent:
        return cls(
            vehicle=vehicle,
            seq=e.seq,
            kind=e.kind,
            query_node=e.query_node,
            matched_node=e.matched_node,
            matched_submap=e.matched_submap,
            confidence=float(e.confidence),
            matched_vehicle=e.matched_vehicle,
        )

    def to_core(self) -> core.LoopEvent:
        return core.LoopEvent(
            seq=self.seq,
            kind=self.kind,
            query_node=self.query_node,
            matched_node=self.matched_node,
            matched_submap=self.matched_submap,
            confidence=self.confidence,
            matched_vehicle=self.matched_vehicle,
        )


class SubmapConfiguration(WireMessage):
    """The submap chain for loop closing (§4.2.1): ids (n,), world poses L(s) (n, 3), relative
    transforms x(s) (n-1, 3) with covariances (n-1, 3, 3), loop pairs (m, 2) of submap ids, the method
    that produced it and its energy (NaN when not computed)."""

    SCHEMA = "hiermap.SubmapConfiguration"
    VERSION = 1
    DIM_CAPS = {"n": MAX_SUBMAPS, "r": MAX_SUBMAPS, "m": MAX_SUBMAPS}

    vehicle: VehicleName
    seq: Seq
    version: Annotated[int, Field(ge=0)]
    submap_ids: Annotated[np.ndarray, Arr("int64", ("n",), ge=0)]
    poses: Annotated[np.ndarray, Arr("float64", ("n", 3))]
    rel: Annotated[np.ndarray, Arr("float64", ("r", 3))]
    rel_cov: Annotated[np.ndarray, Arr("float64", ("r", 3, 3))]
    loops: Annotated[np.ndarray, Arr("int64", ("m", 2), ge=0)]
    method: Annotated[str, Field(max_length=64)] = "odometry"
    energy: Annotated[float, NonFinite(nan=True, inf=True)] = float("nan")

    @classmethod
    def cross_check(cls, values: dict[str, Any], dims: dict[str, int], err: type[Exception]) -> None:
        n, r = dims["n"], dims["r"]
        if r != max(n - 1, 0):
            raise err(f"SubmapConfiguration.rel: {r} relative transforms for {n} submaps (need n-1)")

    @classmethod
    def from_core(
        cls, c: core.SubmapConfiguration, *, vehicle: str = "ugv1", seq: int = 0
    ) -> SubmapConfiguration:
        return cls(
            vehicle=c.vehicle or vehicle,
            seq=seq,
            version=c.version,
            submap_ids=_i64(c.submap_ids),
            poses=_f64(c.poses).reshape(-1, 3),
            rel=_f64(c.rel).reshape(-1, 3),
            rel_cov=_f64(c.rel_cov).reshape(-1, 3, 3),
            loops=_i64(c.loops).reshape(-1, 2),
            method=c.method,
            energy=float(c.energy),
        )

    def to_core(self) -> core.SubmapConfiguration:
        return core.SubmapConfiguration(
            version=self.version,
            submap_ids=self.submap_ids,
            poses=self.poses,
            rel=self.rel,
            rel_cov=self.rel_cov,
            loops=self.loops,
            method=self.method,
            energy=self.energy,
            vehicle=self.vehicle,
        )


class SubmapCloud(WireMessage):
    """The points of one submap, (p, 2) float32 metres in the submap's local frame (its origin L(s)).
    There is no core dataclass: `to_core()` returns the points array."""

    SCHEMA = "hiermap.SubmapCloud"
    VERSION = 1
    DIM_CAPS = {"p": MAX_CLOUD_POINTS}

    vehicle: VehicleName
    seq: Seq
    submap_id: Annotated[int, Field(ge=0)]
    version: Annotated[int, Field(ge=0)]
    points_local_m: Annotated[np.ndarray, Arr("float32", ("p", 2))]

    @classmethod
    def from_core(
        cls,
        points_local_m: np.ndarray,
        *,
        submap_id: int,
        vehicle: str = "ugv1",
        seq: int = 0,
        version: int = 0,
    ) -> SubmapCloud:
        pts = np.ascontiguousarray(points_local_m, dtype=np.float32).reshape(-1, 2)
        return cls(vehicle=vehicle, seq=seq, submap_id=submap_id, version=version, points_local_m=pts)

    def to_core(self) -> np.ndarray:
        return self.points_local_m


class GeoImage(WireMessage):
    """A georeferenced top-view image (§4) as encoded PNG/JPEG bytes plus its georeference (see
    `hiermap.types.GeoImage`: origin_xy_m is the world position of pixel (0, 0)'s centre). Colour
    images are RGB in the core type (converted from/to OpenCV's BGR here)."""

    SCHEMA = "hiermap.GeoImage"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    stamp_s: float
    data: Annotated[bytes, Field(max_length=MAX_IMAGE_BYTES)]
    format: Literal["png", "jpeg"]
    origin_xy_m: Annotated[np.ndarray, Arr("float64", (2,))]
    m_per_px: Annotated[float, Field(ge=1e-9)]
    rotation_rad: float = 0.0
    source: Annotated[str, Field(max_length=1024)] = ""

    @classmethod
    def cross_check(cls, values: dict[str, Any], dims: dict[str, int], err: type[Exception]) -> None:
        data, fmt = values["data"], values["format"]
        magic = b"\x89PNG\r\n\x1a\n" if fmt == "png" else b"\xff\xd8\xff"
        if not data.startswith(magic):
            raise err(
                f"GeoImage.data: {len(data)} bytes do not start with the {fmt} signature "
                f"(first bytes {data[:8]!r})"
            )

    @classmethod
    def from_core(
        cls,
        image: core.GeoImage,
        *,
        vehicle: str = "uav1",
        seq: int = 0,
        stamp_s: float = 0.0,
        format: Literal["png", "jpeg"] = "png",
    ) -> GeoImage:
        import cv2

        from schemas.errors import MessageError

        px = np.asarray(image.pixels)
        if px.dtype != np.uint8 or px.ndim not in (2, 3) or (px.ndim == 3 and px.shape[2] != 3):
            raise MessageError(f"GeoImage.pixels: need (H, W) or (H, W, 3) uint8, got {px.shape} {px.dtype}")
        bgr = px if px.ndim == 2 else px[:, :, ::-1]
        ok, buf = cv2.imencode(".png" if format == "png" else ".jpg", np.ascontiguousarray(bgr))
        if not ok:
            raise MessageError(f"GeoImage.pixels: OpenCV could not encode a {px.shape} image as {format}")
        return cls(
            vehicle=vehicle,
            seq=seq,
            stamp_s=stamp_s,
            data=buf.tobytes(),
            format=format,
            origin_xy_m=_f64(image.origin_xy_m).reshape(2),
            m_per_px=float(image.m_per_px),
            rotation_rad=float(image.rotation_rad),
            source=image.source,
        )

    def to_core(self) -> core.GeoImage:
        import cv2

        from schemas.errors import DecodeError

        px = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if px is None or px.dtype != np.uint8:
            raise DecodeError(
                f"GeoImage.data: {len(self.data)} bytes are not a decodable 8-bit {self.format}"
            )
        if px.ndim == 3:
            px = np.ascontiguousarray(px[:, :, 2::-1])  # BGR(A) -> RGB
        return core.GeoImage(
            pixels=px,
            origin_xy_m=self.origin_xy_m,
            m_per_px=self.m_per_px,
            rotation_rad=self.rotation_rad,
            source=self.source,
        )


class Diagnostics(WireMessage):
    """What one service says about itself: counters, rejected inputs by reason, latency statistics
    (milliseconds over the last reporting window). Wire-only (no core type)."""

    SCHEMA = "hiermap.Diagnostics"
    VERSION = 1

    vehicle: VehicleName
    service: VehicleName
    seq: Seq
    stamp_s: float
    counters: dict[str, int] = Field(default_factory=dict)
    rejected: dict[str, int] = Field(default_factory=dict)
    latency_count: Annotated[int, Field(ge=0)] = 0
    latency_mean_ms: Annotated[float, Field(ge=0.0)] = 0.0
    latency_p50_ms: Annotated[float, Field(ge=0.0)] = 0.0
    latency_p99_ms: Annotated[float, Field(ge=0.0)] = 0.0
    latency_max_ms: Annotated[float, Field(ge=0.0)] = 0.0


class NodeQueryReply(WireMessage):
    """Reply of the `query/node` queryable: where the vehicle is now. relocalized False means it is in
    new territory (T^0) and node_id is the node being built."""

    SCHEMA = "hiermap.NodeQueryReply"
    VERSION = 1

    vehicle: VehicleName
    seq: Seq
    stamp_s: float
    node_id: NodeId
    submap_id: NodeId
    prob: Prob
    relocalized: bool

    @classmethod
    def from_core(cls, b: core.Belief, *, vehicle: str = "ugv1", stamp_s: float = 0.0) -> NodeQueryReply:
        return cls(
            vehicle=vehicle,
            seq=b.seq,
            stamp_s=stamp_s,
            node_id=b.node_id,
            submap_id=b.submap_id,
            prob=float(b.prob),
            relocalized=bool(b.relocalized),
        )


MESSAGE_CLASSES: tuple[type[WireMessage], ...] = (
    Frame,
    Label,
    EigenFrame,
    EigenModel,
    Belief,
    LoopEvent,
    SubmapConfiguration,
    SubmapCloud,
    GeoImage,
    Diagnostics,
    NodeQueryReply,
)
BY_SCHEMA_ID: dict[str, type[WireMessage]] = {c.SCHEMA_ID: c for c in MESSAGE_CLASSES}
