"""A camera's calibration file: what `llmdrone camera calibrate` writes and the camera actor reads.

A TOML file of the camera's name, the image size it was made at, the pinhole intrinsics in
pixels, OpenCV's distortion (k1, k2, p1, p2, k3), the RMS reprojection error, the board and the
date. Intrinsics scale with the image when the source gives another size of the same aspect
ratio (a camera that scales its whole sensor down); another aspect ratio is a crop or a stretch
that the file cannot describe, and is refused.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec

from llmdrone.base.errors import LlmDroneError
from llmdrone.base.toml import load_toml
from llmdrone.schemas.messages import CameraInfo, Intrinsics

ASPECT_TOLERANCE = 0.01
"""Relative difference of aspect ratio still taken as the same (rounding of odd sizes)."""


class CalibrationError(LlmDroneError):
    """A calibration file that cannot be read, or that does not fit the camera's images."""


class Calibration(Intrinsics, frozen=True):
    """The file's fields: the camera's intrinsics, and how they were made."""

    camera: str = "camera"
    rms_px: float = 0.0
    views: int = 0
    date: str = ""
    board: dict[str, str | int | float] = msgspec.field(default_factory=dict)

    def camera_info(self, stamp_ns: int, camera: str) -> CameraInfo:
        intrinsics = {name: getattr(self, name) for name in Intrinsics.__struct_fields__}
        return CameraInfo(stamp_ns=stamp_ns, camera=camera, **intrinsics)

    def for_size(self, width: int, height: int) -> Calibration:
        """These intrinsics for images of another size: the same, scaled, or CalibrationError."""
        if (width, height) == (self.width_px, self.height_px):
            return self
        here, there = width / height, self.width_px / self.height_px
        if abs(here - there) > ASPECT_TOLERANCE * there:
            raise CalibrationError(
                f"the calibration is for {self.width_px}x{self.height_px} images but the camera gives "
                f"{width}x{height}, another aspect ratio (a crop the file cannot describe): calibrate "
                f"again at {width}x{height}, or make the camera give {self.width_px}x{self.height_px}"
            )
        sx, sy = width / self.width_px, height / self.height_px
        # Pixel centres: pixel i covers [i, i + 1), so a scaled point is (u + 0.5) * s - 0.5.
        return msgspec.structs.replace(
            self,
            width_px=width,
            height_px=height,
            fx_px=self.fx_px * sx,
            fy_px=self.fy_px * sy,
            cx_px=(self.cx_px + 0.5) * sx - 0.5,
            cy_px=(self.cy_px + 0.5) * sy - 0.5,
        )

    def to_toml(self) -> str:
        header = (
            "# A camera calibration, written by `llmdrone camera calibrate`; the camera actor reads it\n"
            "# with --calibration. Distortion is OpenCV's (k1, k2, p1, p2, k3).\n"
        )
        return header + msgspec.toml.encode(self).decode()

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_toml())

    @classmethod
    def load(cls, path: Path) -> Calibration:
        calibration = load_toml(path, cls, "the calibration file", CalibrationError)
        numbers = [calibration.fx_px, calibration.fy_px, calibration.cx_px, calibration.cy_px]
        if (
            calibration.width_px <= 0
            or calibration.height_px <= 0
            or calibration.fx_px <= 0
            or calibration.fy_px <= 0
            or not all(math.isfinite(x) for x in [*numbers, *calibration.distortion])
        ):
            raise CalibrationError(f"{path} has a size or focal length that is not positive and finite")
        if len(calibration.distortion) not in (0, 4, 5, 8, 12, 14):
            count = len(calibration.distortion)
            raise CalibrationError(
                f"{path} has {count} distortion coefficients; OpenCV takes 4, 5, 8, 12 or 14"
            )
        return calibration
