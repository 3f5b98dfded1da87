"""A camera's calibration file: what `llmdrone camera calibrate` writes and the camera actor reads.

A TOML file of the camera's name, the image size it was made at, the pinhole intrinsics in
pixels, OpenCV's distortion (k1, k2, p1, p2, k3), the RMS reprojection error, the board and the
date. Intrinsics scale with the image when the source gives another size of the same aspect
ratio (a camera that scales its whole sensor down); another aspect ratio is a crop or a stretch
that the file cannot describe, and is refused.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas.messages import CameraInfo

ASPECT_TOLERANCE = 0.01
"""Relative difference of aspect ratio still taken as the same (rounding of odd sizes)."""


class CalibrationError(LlmDroneError):
    """A calibration file that cannot be read, or that does not fit the camera's images."""


@dataclass(frozen=True)
class Calibration:
    camera: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: list[float]
    rms_px: float = 0.0
    views: int = 0
    date: str = ""
    board: dict[str, str | int | float] = field(default_factory=dict)

    def camera_info(self, stamp_ns: int, camera: str) -> CameraInfo:
        return CameraInfo(
            stamp_ns=stamp_ns,
            camera=camera,
            width_px=self.width_px,
            height_px=self.height_px,
            fx_px=self.fx_px,
            fy_px=self.fy_px,
            cx_px=self.cx_px,
            cy_px=self.cy_px,
            distortion=list(self.distortion),
        )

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
        return replace(
            self,
            width_px=width,
            height_px=height,
            fx_px=self.fx_px * sx,
            fy_px=self.fy_px * sy,
            cx_px=(self.cx_px + 0.5) * sx - 0.5,
            cy_px=(self.cy_px + 0.5) * sy - 0.5,
        )

    def to_toml(self) -> str:
        lines = [
            "# A camera calibration, written by `llmdrone camera calibrate`; the camera actor reads it",
            "# with --calibration. Distortion is OpenCV's (k1, k2, p1, p2, k3).",
            f"camera = {_toml(self.camera)}",
            f"date = {_toml(self.date)}",
            f"width_px = {self.width_px}",
            f"height_px = {self.height_px}",
            f"fx_px = {_toml(self.fx_px)}",
            f"fy_px = {_toml(self.fy_px)}",
            f"cx_px = {_toml(self.cx_px)}",
            f"cy_px = {_toml(self.cy_px)}",
            f"distortion = [{', '.join(_toml(k) for k in self.distortion)}]",
            f"rms_px = {_toml(self.rms_px)}",
            f"views = {self.views}",
            "",
            "[board]",
            *(f"{key} = {_toml(value)}" for key, value in self.board.items()),
        ]
        return "\n".join(lines) + "\n"

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_toml())

    @classmethod
    def load(cls, path: Path) -> Calibration:
        try:
            data = tomllib.loads(path.read_text())
        except OSError as exc:
            raise CalibrationError(f"cannot read the calibration file {path}: {exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{path} is not a TOML calibration file: {exc}") from None
        try:
            distortion = [float(k) for k in data.get("distortion", [])]
            calibration = cls(
                camera=str(data.get("camera", "camera")),
                width_px=int(data["width_px"]),
                height_px=int(data["height_px"]),
                fx_px=float(data["fx_px"]),
                fy_px=float(data["fy_px"]),
                cx_px=float(data["cx_px"]),
                cy_px=float(data["cy_px"]),
                distortion=distortion,
                rms_px=float(data.get("rms_px", 0.0)),
                views=int(data.get("views", 0)),
                date=str(data.get("date", "")),
                board=dict(data.get("board", {})),
            )
        except KeyError as exc:
            raise CalibrationError(f"{path} lacks {exc.args[0]}, which a calibration file needs") from None
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{path} has a field of the wrong type: {exc}") from None
        numbers = [calibration.fx_px, calibration.fy_px, calibration.cx_px, calibration.cy_px, *distortion]
        if (
            calibration.width_px <= 0
            or calibration.height_px <= 0
            or calibration.fx_px <= 0
            or calibration.fy_px <= 0
            or not all(math.isfinite(x) for x in numbers)
        ):
            raise CalibrationError(f"{path} has a size or focal length that is not positive and finite")
        if len(distortion) not in (0, 4, 5, 8, 12, 14):
            raise CalibrationError(
                f"{path} has {len(distortion)} distortion coefficients; OpenCV takes 4, 5, 8, 12 or 14"
            )
        return calibration


def _toml(value: str | int | float) -> str:
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, float):
        return repr(value)
    return str(value)
