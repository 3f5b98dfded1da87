"""The sim's fixed camera: a pinhole looking down at the pad from above one edge."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pybullet as p

from llmdrone.schemas.messages import CameraInfo, Vec3
from llmdrone.schemas.pad import PadLayout


@dataclass(frozen=True)
class SimCamera:
    width_px: int
    height_px: int
    eye_m: Vec3
    target_m: Vec3
    fov_deg: float = 60.0
    """Vertical field of view."""

    @classmethod
    def over(cls, layout: PadLayout, width_px: int = 640, height_px: int = 480) -> SimCamera:
        """A camera that sees the whole printed pad and the supply beside it."""
        centre = layout.size_m / 2
        reach = layout.size_m / 2 + layout.margin_m
        height = 2.0 * reach + 0.1
        return cls(
            width_px,
            height_px,
            (centre - 0.05, centre - 0.35 * reach, height),
            (centre - 0.05, centre, 0.0),
        )

    def view(self) -> list[float]:
        return p.computeViewMatrix(self.eye_m, self.target_m, [0, 1, 0])

    def projection(self) -> list[float]:
        return p.computeProjectionMatrixFOV(self.fov_deg, self.width_px / self.height_px, 0.05, 10.0)

    def info(self, stamp_ns: int, name: str) -> CameraInfo:
        focal = (self.height_px / 2) / math.tan(math.radians(self.fov_deg) / 2)
        return CameraInfo(
            stamp_ns=stamp_ns,
            camera=name,
            width_px=self.width_px,
            height_px=self.height_px,
            fx_px=focal,
            fy_px=focal,
            cx_px=self.width_px / 2,
            cy_px=self.height_px / 2,
        )
