"""Image geometry of the pad: find it by its AprilTags, rectify it to a top-down view, and see
which cells hold a block."""

from __future__ import annotations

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
    """A top-down image of the grid, PX_PER_CELL pixels a cell, row 0 at the pad's top edge."""
    scale = PX_PER_CELL / layout.cell_m
    side = layout.cells * PX_PER_CELL
    pad_to_rect = np.array([[scale, 0, 0], [0, -scale, side], [0, 0, 1]], np.float64)
    return cv2.warpPerspective(bgr, pad_to_rect @ pose.image_to_pad, (side, side))


def decode_jpeg(data: bytes | memoryview, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """A BGR image (or grey, with cv2.IMREAD_GRAYSCALE), or None if the bytes are not an image."""
    if not data:
        return None
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error:
        return None
    return image if image is not None and image.size else None


OCCUPIED_BELOW = 190
"""A cell whose centre is darker than this (0 to 255) holds a block: the pad is printed white,
the blocks are grey."""


def occupied_cells(rectified: np.ndarray, layout: PadLayout) -> list[Cell]:
    """Every cell of a rectified pad view whose centre is covered by a block."""
    gray = cv2.cvtColor(rectified, cv2.COLOR_BGR2GRAY)
    inset = PX_PER_CELL // 4
    cells = []
    for x in range(layout.cells):
        for y in range(layout.cells):
            row = (layout.cells - 1 - y) * PX_PER_CELL
            patch = gray[
                row + inset : row + PX_PER_CELL - inset,
                x * PX_PER_CELL + inset : (x + 1) * PX_PER_CELL - inset,
            ]
            if patch.size and float(np.median(patch)) < OCCUPIED_BELOW:
                cells.append((x, y))
    return cells
