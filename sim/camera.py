"""The sim's fixed cameras: a pinhole looking down at the pad from above one edge, and an oblique
one that sees the blocks' sides.

pybullet gives the camera as OpenGL view and projection matrices. ``intrinsics()`` and
``extrinsics()`` give the same camera in OpenCV's convention (x right, y down, z forward, pixel
(col, row)), matched to the pixels of pybullet's ER_TINY_RENDERER: it samples pixel column i at
x = i in the viewport and stores its rows bottom-up, which puts the principal point at
(W/2, H/2 - 1) rather than at the image's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet as p

from llmdrone.schemas.messages import CameraInfo, Vec3
from llmdrone.schemas.pad import PadLayout

NEAR_M = 0.05
FAR_M = 10.0
_GL_TO_CV = np.diag([1.0, -1.0, -1.0])
"""OpenGL's camera looks down -z with y up; OpenCV's looks down +z with y down."""


@dataclass(frozen=True)
class SimCamera:
    width_px: int
    height_px: int
    eye_m: Vec3
    target_m: Vec3
    fov_deg: float = 60.0
    """Vertical field of view."""
    up_m: Vec3 = (0.0, 1.0, 0.0)
    """The world direction that is up in the image."""

    @classmethod
    def over(cls, layout: PadLayout, width_px: int = 1280, height_px: int = 720) -> SimCamera:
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

    @classmethod
    def oblique(
        cls,
        layout: PadLayout,
        azimuth_deg: float,
        elevation_deg: float,
        width_px: int = 1280,
        height_px: int = 720,
    ) -> SimCamera:
        """A camera that looks at the pad's centre from a direction (azimuth from the pad's x axis,
        elevation above it), as near as it can while the pad and its tags stay in the frame."""
        if not 10.0 <= elevation_deg <= 80.0:
            raise ValueError(f"an oblique camera's elevation is 10 to 80 degrees, not {elevation_deg:g}")
        centre = layout.size_m / 2
        az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        target = (centre, centre, 0.0)
        edge = layout.size_m + layout.margin_m
        corners = [(x, y, 0.0) for x in (-layout.margin_m, edge) for y in (-layout.margin_m, edge)]
        distance = layout.size_m
        while True:
            eye = tuple(float(v) for v in np.asarray(target) + distance * direction)
            camera = cls(width_px, height_px, eye, target, up_m=(0.0, 0.0, 1.0))  # type: ignore[arg-type]
            seen = camera.project(corners)
            inside = (seen > 0.05 * np.array([width_px, height_px])) & (
                seen < 0.95 * np.array([width_px, height_px])
            )
            if np.all(inside) or distance > 20 * layout.size_m:
                return camera
            distance *= 1.05

    def view(self) -> list[float]:
        return p.computeViewMatrix(self.eye_m, self.target_m, self.up_m)

    def projection(self) -> list[float]:
        return p.computeProjectionMatrixFOV(self.fov_deg, self.width_px / self.height_px, NEAR_M, FAR_M)

    def intrinsics(self) -> npt.NDArray[np.float64]:
        """K, the 3x3 intrinsic matrix, read from the projection matrix."""
        gl = _matrix(self.projection())
        w, h = self.width_px, self.height_px
        return np.array(
            [
                [gl[0, 0] * w / 2, 0.0, (1 - gl[0, 2]) * w / 2],
                [0.0, gl[1, 1] * h / 2, (1 + gl[1, 2]) * h / 2 - 1],
                [0.0, 0.0, 1.0],
            ]
        )

    def extrinsics(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(R, t) with x_camera = R @ x_world + t, read from the view matrix."""
        gl = _matrix(self.view())
        return _GL_TO_CV @ gl[:3, :3], _GL_TO_CV @ gl[:3, 3]

    def project(self, points_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Pixels (col, row) of world points, shape (N, 2) for (N, 3) points, NaN behind the camera."""
        points = np.atleast_2d(np.asarray(points_m, np.float64))
        rotation, translation = self.extrinsics()
        camera = points @ rotation.T + translation
        pixels = camera @ self.intrinsics().T
        with np.errstate(divide="ignore", invalid="ignore"):
            out = pixels[:, :2] / pixels[:, 2:]
        out[camera[:, 2] <= 0] = np.nan
        return out

    def info(self, stamp_ns: int, name: str) -> CameraInfo:
        k = self.intrinsics()
        return CameraInfo(
            stamp_ns=stamp_ns,
            camera=name,
            width_px=self.width_px,
            height_px=self.height_px,
            fx_px=float(k[0, 0]),
            fy_px=float(k[1, 1]),
            cx_px=float(k[0, 2]),
            cy_px=float(k[1, 2]),
        )


def _matrix(column_major: list[float]) -> npt.NDArray[np.float64]:
    return np.asarray(column_major, np.float64).reshape(4, 4).T
