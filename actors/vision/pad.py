"""Image geometry of the pad: find it by its AprilTags, rectify it to a top-down view, and see
which cells hold a block."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from llmdrone.actors.vision.detector import BlockDetector, Detection
from llmdrone.actors.vision.tags import TagDetector, tag_corners
from llmdrone.actors.vision.workarea import Roi, homography_projector, work_area_roi
from llmdrone.schemas.messages import Cell
from llmdrone.schemas.pad import PadLayout

PX_PER_CELL = 40
"""Resolution of the rectified pad image."""
HULL_FIT_STEPS = 3
"""Steps of the fit of a lone block's image to its blob: each leaves about 3% of the error."""
MIN_BLOB_BLOCKS = 0.3
"""A blob of block pixels smaller than this share of a block is noise, or a block's edge seen
past its neighbour."""


@dataclass(frozen=True)
class PadPose:
    image_to_pad: np.ndarray
    """Homography from image pixels to pad metres."""
    tags_seen: list[int]
    tag_px: dict[int, tuple[float, float]] = field(default_factory=dict)
    """Each corner tag's centre in the image."""


class PadFinder:
    def __init__(self, layout: PadLayout) -> None:
        self.layout = layout
        self._detector = TagDetector()
        self._corners = {i: tag_corners(c, layout.tag_m)[:, :2] for i, c in layout.tag_centres_m().items()}

    def find(self, bgr: np.ndarray) -> PadPose | None:
        """The pad's pose in an image, or None unless all four corner tags are visible. The
        homography fits all sixteen tag corners."""
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr
        found = {
            i: t for i, t in self._detector.detect(gray, set(self._corners)).items() if i in self._corners
        }
        if len(found) < 4:
            return None
        ids = sorted(found)
        image_pts = np.concatenate([found[i].corners_px for i in ids])
        pad_pts = np.concatenate([self._corners[i] for i in ids])
        homography, _ = cv2.findHomography(image_pts, pad_pts)
        if homography is None:
            return None
        centres = {i: (float(found[i].centre_px[0]), float(found[i].centre_px[1])) for i in ids}
        return PadPose(homography, ids, centres)


def work_area(view: PadPose, layout: PadLayout, shape: tuple[int, ...]) -> Roi:
    """The pad and the supply in a frame: the view the block detector was trained on."""
    return work_area_roi(layout, homography_projector(view.image_to_pad), (shape[1], shape[0]))


def blocks_on_pad(
    detector: BlockDetector, bgr: np.ndarray, view: PadPose, layout: PadLayout
) -> list[Detection]:
    """The detector's blocks between the pad's corner tags."""
    points = np.array(list(view.tag_px.values()))
    (x0, y0), (x1, y1) = points.min(axis=0), points.max(axis=0)
    found = detector.detect(bgr, work_area(view, layout, bgr.shape))
    return [d for d in found if x0 <= d.centre[0] <= x1 and y0 <= d.centre[1] <= y1]


def rectify(bgr: np.ndarray, pose: PadPose, layout: PadLayout) -> np.ndarray:
    """A top-down image of the grid and of a border of the pad around it (border_px wide, short of
    the corner tags), PX_PER_CELL pixels a cell, the top row first."""
    scale, border = PX_PER_CELL / layout.cell_m, border_px(layout)
    side = layout.cells * PX_PER_CELL + 2 * border
    pad_to_rect = np.array([[scale, 0, border], [0, -scale, side - border], [0, 0, 1]], np.float64)
    return cv2.warpPerspective(bgr, pad_to_rect @ pose.image_to_pad, (side, side))


def border_px(layout: PadLayout) -> int:
    """The border rectify keeps around the grid: a block whose centre is just off the grid is seen
    whole there, and found off it."""
    return int(layout.tag_gap_m / layout.cell_m * PX_PER_CELL)


def decode_jpeg(data: bytes | memoryview, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """A BGR image (or grey, with cv2.IMREAD_GRAYSCALE), or None if the bytes are not an image."""
    if not data:
        return None
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error:
        return None
    return image if image is not None and image.size else None


DARK_BELOW = 120
"""Grey level under which a pixel of the pad's view is a block: the pad is printed white, its
grid lines light grey (150)."""
SATURATED_ABOVE = 80
"""Saturation over which a pixel is a block: coloured blocks on a white and grey pad."""


def block_pixels(bgr: np.ndarray) -> np.ndarray:
    """The pixels that show a block, as a boolean mask: dark, or coloured, on the white and grey
    pad, without specks."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    mask = ((grey < DARK_BELOW) | (hsv[:, :, 1] > SATURATED_ABOVE)).astype(np.uint8)
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)


def occupied_cells(
    rectified: np.ndarray, layout: PadLayout, eye_m: tuple[float, float, float] | None = None
) -> list[Cell]:
    """Every cell of a rectified pad view that a block rests in. Each blob of block pixels the
    size of one block's image is one block; a larger blob (blocks that touch) holds a block in each
    cell it covers the middle of. With eye_m, the camera's position over the pad, a lone block is
    placed by its top: the view is rectified at the blocks' tops, and there a block's sides, below
    its top, lie on the camera's side of it."""
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(
        block_pixels(rectified).astype(np.uint8)
    )
    per_m, border = PX_PER_CELL / layout.cell_m, border_px(layout)
    bottom = layout.cells * PX_PER_CELL + border  # the grid's edge at y = 0, in the view
    block_side = layout.block_m * per_m
    block_px = block_side**2
    inset = PX_PER_CELL // 4
    cells: set[Cell] = set()
    for i in range(1, count):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if area < MIN_BLOB_BLOCKS * block_px:
            continue
        (u, v), lone_px = tuple(centroids[i]), block_px
        if eye_m is not None:
            under = (border + eye_m[0] * per_m, bottom - eye_m[1] * per_m)
            shrink = (eye_m[2] - layout.block_m) / eye_m[2]
            (u, v), lone_px = _lone_block_top((u, v), under, shrink, block_side)
        if area < 1.5 * lone_px:
            cells.add((math.floor((u - border) / PX_PER_CELL), math.floor((bottom - v) / PX_PER_CELL)))
            continue
        blob = labels == i
        for x in range(layout.cells):
            for y in range(layout.cells):
                row, column = bottom - (y + 1) * PX_PER_CELL, border + x * PX_PER_CELL
                middle = blob[
                    row + inset : row + PX_PER_CELL - inset,
                    column + inset : column + PX_PER_CELL - inset,
                ]
                if middle.size and middle.mean() >= 0.5:
                    cells.add((x, y))
    return sorted(c for c in cells if layout.contains(c))


def _lone_block_top(
    centroid: tuple[float, float], under: tuple[float, float], shrink: float, block_side: float
) -> tuple[tuple[float, float], float]:
    """Where a lone block's top lies in a view rectified at the height of its top, and the area
    of its image there. That image is the hull of its top and of its base, and the base is its
    top shrunk towards the point under the camera by shrink; the top is moved until that hull's
    centroid meets the blob's."""
    square = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], np.float64) * block_side / 2
    target = np.array(centroid)
    top = target.copy()
    area = block_side**2
    for _ in range(HULL_FIT_STEPS):
        corners = top + square
        base = np.asarray(under) + shrink * (corners - under)
        moments = cv2.moments(cv2.convexHull(np.vstack([corners, base]).astype(np.float32)))
        area = moments["m00"]
        top += target - np.array([moments["m10"], moments["m01"]]) / area
    return (float(top[0]), float(top[1])), float(area)
