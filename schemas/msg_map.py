"""Wire messages of the map and its appearance prior (thesis §4): SubmapConfiguration, SubmapCloud,
GeoImage."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from hiermap import types as core
from schemas.base import WireMessage
from schemas.fields import Arr, NonFinite
from schemas.msg_common import (
    MAX_CLOUD_POINTS,
    MAX_IMAGE_BYTES,
    MAX_SUBMAPS,
    Seq,
    VehicleName,
    _f64,
    _i64,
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
