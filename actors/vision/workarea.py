"""The work area: the part of a frame where blocks can be, the printed pad and the supply.

The block detector looks at this crop of the frame rather than the whole frame: from the sim's
camera the work area is about 560 x 480 pixels of a 1280 x 720 frame, so letterboxed to the
detector's input it keeps blocks about twice as large as the whole frame would at the same input
size (see actors/vision/models/README.md for the measurement).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from llmdrone.schemas.pad import PadLayout

Roi = tuple[int, int, int, int]
"""x0, y0, x1, y1 in image pixels, x1 and y1 exclusive."""
Project = Callable[[npt.ArrayLike], npt.NDArray[np.float64]]
"""World points (N, 3) in metres to pixels (N, 2)."""

MARGIN_PX = 24
"""Room around the work area's outline, for blocks just beyond it and a hanging block."""


def work_area_points_m(layout: PadLayout, height_m: float | None = None) -> npt.NDArray[np.float64]:
    """Points that outline the work area: the printed pad and the supply, from the floor up
    to height_m (default: two blocks high)."""
    top = 2 * layout.block_m if height_m is None else height_m
    lo, hi = -layout.margin_m, layout.size_m + layout.margin_m
    half = layout.block_m / 2
    xy = [(lo, lo), (hi, lo), (hi, hi), (lo, hi)]
    for slot in range(layout.supply_slots):
        x, y, _ = layout.supply_slot_m(slot)
        xy += [(x - half, y - half), (x - half, y + half), (x + half, y - half), (x + half, y + half)]
    return np.array([(x, y, z) for x, y in xy for z in (0.0, top)], np.float64)


def work_area_roi(
    layout: PadLayout, project: Project, image_size: tuple[int, int], margin_px: int = MARGIN_PX
) -> Roi:
    """The work area's bounding box in a frame of (width, height), with a margin, clipped."""
    pixels = project(work_area_points_m(layout))
    pixels = pixels[np.isfinite(pixels).all(axis=1)]
    width, height = image_size
    if not len(pixels):
        return (0, 0, width, height)
    x0, y0 = np.floor(pixels.min(axis=0)) - margin_px
    x1, y1 = np.ceil(pixels.max(axis=0)) + margin_px
    return (
        int(np.clip(x0, 0, width - 1)),
        int(np.clip(y0, 0, height - 1)),
        int(np.clip(x1, 1, width)),
        int(np.clip(y1, 1, height)),
    )


def homography_projector(image_to_pad: npt.NDArray[np.float64]) -> Project:
    """A projector from a pad pose's homography (image pixels to pad metres): exact on the floor,
    close enough above it for a region of interest."""
    pad_to_image = np.linalg.inv(image_to_pad)

    def project(points_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        points = np.atleast_2d(np.asarray(points_m, np.float64))
        h = np.column_stack([points[:, :2], np.ones(len(points))]) @ pad_to_image.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return h[:, :2] / h[:, 2:]

    return project
