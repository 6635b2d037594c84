"""UAV service: publishes a georeferenced top-view image (thesis §4, the appearance prior I) on
`<p>/uav/<uav>/image` and keeps it cached for late joiners (`get` on the key returns it).

The image comes from a recording (`--recording FILE.mcap`: its first GeoImage) or from an image file
(`--image top.png --origin-x .. --origin-y .. --m-per-px ..`, origin = world position of the top-left
pixel centre, see `hiermap.types.GeoImage`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from pydantic import Field

from hiermap.errors import InputError
from schemas import messages as m
from services.settings import ServiceSettings
from services.stage import StageLogic, StageRuntime


class UavSettings(ServiceSettings):
    vehicle: str = Field("uav1", description="The UAV's name (its image key is <prefix>/uav/<name>/image).")
    recording: str | None = Field(None, description="MCAP with a GeoImage to publish.")
    image: str | None = Field(None, description="PNG/JPEG top-view image file.")
    origin_x: float = 0.0
    origin_y: float = 0.0
    m_per_px: float = Field(0.1, gt=0)
    rotation: float = 0.0


def load_image(s: UavSettings) -> Any:
    from hiermap.types import GeoImage

    if s.recording:
        from schemas.recording import read_images

        images = read_images(s.recording)
        if not images:
            raise InputError(f"uav: {s.recording} holds no GeoImage; pass --image FILE.png instead")
        return images[0]
    if s.image:
        import cv2

        px = cv2.imread(s.image, cv2.IMREAD_UNCHANGED)
        if px is None:
            raise InputError(f"uav: --image {s.image!r} is not a readable PNG/JPEG file")
        if px.ndim == 3:
            px = np.ascontiguousarray(px[:, :, 2::-1])
        return GeoImage(
            pixels=px,
            origin_xy_m=np.array([s.origin_x, s.origin_y]),
            m_per_px=s.m_per_px,
            rotation_rad=s.rotation,
            source=s.image,
        )
    raise InputError("uav: nothing to publish; pass --recording FILE.mcap or --image FILE.png")


class UavStage(StageLogic):
    name = "uav"

    def __init__(self, settings: UavSettings, keys: Any):
        self.settings = settings
        self.keys = keys
        self.image = load_image(settings)
        self.sent = False

    def outputs(self) -> dict[str, str]:
        return {"image": self.keys.uav_image(self.settings.vehicle)}

    def setup(self, runtime: StageRuntime) -> None:
        msg = m.GeoImage.from_core(self.image, vehicle=self.settings.vehicle, seq=0, stamp_s=time.time())
        from services import wire

        payload, encoding = wire.encode(msg)
        runtime.outputs["image"].put(0, payload, encoding)
        runtime.diag.processed = 1
