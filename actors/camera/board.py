"""Calibration boards: a checkerboard or a ChArUco board, found in an image, and drawn to print."""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

DICTIONARIES = {
    name.removeprefix("DICT_"): getattr(cv2.aruco, name)
    for name in dir(cv2.aruco)
    if name.startswith("DICT_")
}
DEFAULT_DICTIONARY = "5X5_100"
MIN_CHARUCO_CORNERS = 6
"""Fewer corners of a ChArUco board in a view say too little about the camera to use it."""


def grid_size(text: str) -> tuple[int, int]:
    """An argparse type: COLSxROWS, each at least 2."""
    found = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not found or min(int(found[1]), int(found[2])) < 2:
        raise ValueError(text)
    return int(found[1]), int(found[2])


@dataclass(frozen=True)
class View:
    """A board found in an image: its points on the board (mm, z = 0) and in the image (px)."""

    object_points: np.ndarray
    image_points: np.ndarray


@dataclass(frozen=True)
class Board:
    kind: str
    """"checkerboard" or "charuco"."""
    cols: int
    rows: int
    """A checkerboard's inner corners, a ChArUco board's squares."""
    square_mm: float
    marker_mm: float = 0.0
    dictionary: str = DEFAULT_DICTIONARY

    def describe(self) -> str:
        if self.kind == "checkerboard":
            return f"{self.cols}x{self.rows} checkerboard (inner corners), {self.square_mm:g} mm squares"
        return (
            f"{self.cols}x{self.rows} ChArUco board (squares), {self.square_mm:g} mm squares, "
            f"{self.marker_mm:g} mm {self.dictionary} markers"
        )

    def fields(self) -> dict[str, str | int | float]:
        """What a calibration file says of its board."""
        out: dict[str, str | int | float] = {
            "kind": self.kind,
            "cols": self.cols,
            "rows": self.rows,
            "square_mm": self.square_mm,
        }
        if self.kind == "charuco":
            out |= {"marker_mm": self.marker_mm, "dictionary": self.dictionary}
        return out

    def squares(self) -> tuple[int, int]:
        return (self.cols + 1, self.rows + 1) if self.kind == "checkerboard" else (self.cols, self.rows)

    def charuco(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary])
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_mm, dictionary)

    def detector(self) -> Detector:
        return Detector(self)

    def image(self, px_per_mm: float, margin_mm: float) -> np.ndarray:
        """The board drawn at px_per_mm, with a white margin (detectors need a quiet zone)."""
        cols, rows = self.squares()
        square = round(self.square_mm * px_per_mm)
        margin = round(margin_mm * px_per_mm)
        width, height = cols * square + 2 * margin, rows * square + 2 * margin
        if self.kind == "charuco":
            return self.charuco().generateImage((width, height), marginSize=margin, borderBits=1)
        image = np.full((height, width), 255, np.uint8)
        for r in range(rows):
            for c in range(cols):
                if (r + c) % 2 == 0:
                    y, x = margin + r * square, margin + c * square
                    image[y : y + square, x : x + square] = 0
        return image

    def write_png(self, path: Path, dpi: float, margin_mm: float = 15.0) -> tuple[float, float, float]:
        """Write the board to print at 100% scale on a printer of dpi; returns its width and height
        and its squares' side in mm, as printed (a square is a whole number of dots)."""
        image = self.image(dpi / 25.4, margin_mm)
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise OSError(f"cannot encode {path}")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(_with_dpi(png.tobytes(), dpi))
        height, width = image.shape
        mm = 25.4 / dpi
        return width * mm, height * mm, round(self.square_mm * dpi / 25.4) * mm


class Detector:
    """Finds one board in grey images."""

    def __init__(self, board: Board) -> None:
        self.board = board
        if board.kind == "charuco":
            self._charuco = board.charuco()
            self._detector = cv2.aruco.CharucoDetector(self._charuco)
        else:
            grid = np.mgrid[0 : board.cols, 0 : board.rows].T.reshape(-1, 2)
            self._corners = np.zeros((board.cols * board.rows, 3), np.float32)
            self._corners[:, :2] = grid * board.square_mm

    def find(self, gray: np.ndarray) -> View | None:
        if self.board.kind == "charuco":
            return self._find_charuco(gray)
        size = (self.board.cols, self.board.rows)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        found, corners = cv2.findChessboardCorners(gray, size, flags=flags)
        if not found:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 0.001)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
        return View(self._corners.copy(), corners.reshape(-1, 2).astype(np.float32))

    def _find_charuco(self, gray: np.ndarray) -> View | None:
        corners, ids, _, _ = self._detector.detectBoard(gray)
        if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
            return None
        if self._charuco.checkCharucoCornersCollinear(ids):
            return None
        object_points, image_points = self._charuco.matchImagePoints(corners, ids)  # type: ignore[call-overload]
        return View(
            object_points.reshape(-1, 3).astype(np.float32), image_points.reshape(-1, 2).astype(np.float32)
        )


def _with_dpi(png: bytes, dpi: float) -> bytes:
    """A PNG with a pHYs chunk, so that an image viewer prints it at its real size."""
    per_metre = round(dpi / 0.0254)
    body = b"pHYs" + struct.pack(">IIB", per_metre, per_metre, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body))
    end_of_header = 8 + 8 + 13 + 4  # the signature, then the IHDR chunk
    return png[:end_of_header] + chunk + png[end_of_header:]
