"""The current-state detector: which cell a dropped block landed in, and at what level.

The changed region between a frame from before a drop-off and one from after it is the new
block, less whatever nearer blocks hide of it. Three ways to turn it into a cell are kept, so that
bench/vision.py can measure each against the sim's truth:

- ``interpolated``: the paper's. The region's centroid is placed between the four corner tags by
  bilinear interpolation, which ignores perspective.
- ``homography``: the centroid through the homography of the four tags onto the pad plane.
- either of those, ``height-corrected``: the block's centre is half a block above the pad, so its
  image lies on a ray that meets the pad plane beyond it, away from the camera. The camera's
  centre (from the tags' SE(3) pose) gives that ray, and the point half a block up on it.

Stacked or placed behind: a block that comes to rest on an occupied cell and one that lands in
the cell behind it both change a region next to the occupied cell. The paper tells them apart by
the distance to the occupied cell and the area of the change (``paper_level``). The model-based
classifier (``classify``) instead predicts, for the new block on the pad and on each block near
it, the region it would change, fits each one's position and yaw to the observed region, and
keeps the best fit that physics allows. A face of the new block changes a pixel when its colour
differs from that pixel in the frame before; its colour is that of the faces that look the same
way on the blocks already there, seen in that frame. So a top over a top, or a side over the side
of the block below, changes nothing, as in the image, and a block bridging two others is seen as
such. From a
camera nearly overhead, a block one level up looks much like one a few millimetres further out on
the pad, and only one of the two clears the blocks already there. That test needs where those
blocks really are, so vision keeps each block as it measured it when it landed (``Block``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from llmdrone.schemas.messages import CameraInfo, Cell, Pose
from llmdrone.schemas.pad import PadLayout

Mask = npt.NDArray[np.bool_]
Floats = npt.NDArray[np.float64]

HEIGHT_AT = 0.75
"""Where, as a share of a block's height, the centroid of its image lies: its top face shows
most. Chosen on bench/vision.py's placements (0.5 to 1.0 tried)."""
DIFF_THRESHOLD = 40
"""Grey-level change (largest over the three channels) that counts as changed."""
MAX_BLOCK_FRACTION = 4.0
"""A changed region larger than this many blocks' images is something else: the drone, a hand."""
MIN_BLOCK_FRACTION = 0.03
"""A changed region smaller than this share of a block's image is noise. A block set squarely on
another changes little more (bench/vision.py saw 0.014 of it). Chosen on bench/vision.py's
placements (seeds 1, 3 to 8): 0.02 and 0.03 put the same blocks in their cells within one in 3405
and find no drop-off in any of the 406 trials that placed nothing; with 0.05, 7 fewer blocks were
put in their cells. 0.03 keeps more margin over sensor noise. Held-out seeds 9 and 10 gave the
same figures with 0.03 as with 0.05."""
PAPER_DISTANCE_CELLS = 1.0
"""The paper's rule: a change whose centre maps this close to an occupied cell's centre may be a
block stacked on it. Chosen on bench/vision.py's placements (seed 1)."""
PAPER_AREA_FRACTION = 0.7
"""The paper's rule: such a change smaller than this share of a lone block's image is a block
stacked there (a top on a top changes little); a larger one is a block in the cell under it.
Chosen on bench/vision.py's placements (seed 1)."""
STACK_SEARCH_CELLS = 1.5
"""The model-based classifier tries stacking on blocks this close to the centroid."""
STACK_SMALL_FRACTION = 0.4
"""A change smaller than this share of a lone block's image, on or next to a block, is a block
resting on one near it: a block in the cell behind, even half hidden, changes more. Chosen on
bench/vision.py's placements (seeds 1, 3, 5 and 6); with the faces' colours (seeds 1, 3 to 8),
0.3 scored the same and 0.5 one cell fewer."""
ON_TOP_GRIDS_M = ((0.003, 0.012), (0.001, 0.002), (0.0005, 0.0005))
"""A block resting on another is looked for within 12 mm of square on it, by 3 mm, then 1 mm and
0.5 mm: where its sides barely change the image, the centroid of what changed misplaces it."""
OVERLAP_ALLOWED_M = 0.002
"""Two blocks at one level may seem to overlap this much: their yaw and measured positions are
not exact. Chosen on bench/vision.py's placements (seeds 1, 3, 5 and 6)."""
SUPPORT_REACH_M = 0.014
"""A block rests one level up when its centre is this close, along each pad axis, to a block
below it: less than a block's side, since a magnet holds an overhang. Chosen on bench/vision.py's
placements (seeds 1, 3, 5 and 6)."""
IMPLAUSIBLE_PER_M = 100.0
"""What a fit loses, in overlap (IoU), for each metre it would have to move to rest where it is:
0.1 a millimetre, about what a fit's and a measurement's errors add up to. Chosen on
bench/vision.py's placements (seeds 1, 3 to 8), and again with the faces' colours: 50 lost 7
decisions of 1260, 200 lost 2 cells of 3405."""
TOP_FACE = 1
"""The label of a block's top in a face image; its sides follow it."""
MIN_FACE_PX = 8
"""A kind of face shows its colour when known blocks show this many pixels of it, away from edges."""
FIT_STEPS = 6
YAWS_DEG = (-20.0, -15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0)
"""The yaws a fitted block is tried at: a drop-off turns a block by up to about 15 degrees."""


@dataclass(frozen=True)
class PadCamera:
    """The camera seen from the pad: x_camera = rotation @ x_pad + translation, then OpenCV's
    pinhole with distortion."""

    k: Floats
    distortion: Floats
    rotation: Floats
    translation: Floats

    @classmethod
    def from_pose(cls, info: CameraInfo, pad_to_camera: Pose) -> PadCamera:
        x, y, z, w = pad_to_camera.rotation_xyzw
        rotation = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        k = np.array([[info.fx_px, 0, info.cx_px], [0, info.fy_px, info.cy_px], [0, 0, 1]], np.float64)
        return cls(
            k, np.asarray(info.distortion, np.float64), rotation, np.asarray(pad_to_camera.translation_m)
        )

    @property
    def centre_m(self) -> Floats:
        """The camera's centre in the pad frame."""
        return -self.rotation.T @ self.translation

    def project(self, points_m: npt.ArrayLike) -> Floats:
        points = np.asarray(points_m, np.float64).reshape(-1, 3)
        rvec, _ = cv2.Rodrigues(self.rotation)
        pixels, _ = cv2.projectPoints(points, rvec, self.translation, self.k, self.distortion)
        return np.asarray(pixels, np.float64).reshape(-1, 2)

    def plane_to_pad(self, height_m: float) -> Floats:
        """The homography from image pixels to pad (x, y) on the plane height_m above the pad
        (distortion aside): the pad's own homography, raised."""
        r = self.rotation
        pad_to_image = self.k @ np.column_stack([r[:, 0], r[:, 1], height_m * r[:, 2] + self.translation])
        return np.asarray(np.linalg.inv(pad_to_image), np.float64)

    def undistort(self, pixel: tuple[float, float]) -> tuple[float, float]:
        """The pixel a distortion-free camera with the same K would have seen."""
        if not self.distortion.size:
            return pixel
        out = cv2.undistortPoints(np.array([[pixel]], np.float64), self.k, self.distortion, P=self.k)
        return float(out[0, 0, 0]), float(out[0, 0, 1])


@dataclass(frozen=True)
class Region:
    """The largest changed region between two frames."""

    mask: Mask
    centroid_px: tuple[float, float]
    area_px: int


@dataclass(frozen=True)
class Placement:
    cell: Cell | None
    level: int
    score: float
    """How well the prediction fits: the overlap (IoU) for the model-based classifier."""
    block: Block | None = None
    """The block as the classifier fitted it: its centre on the pad, level and yaw."""


def changed_regions(
    before: np.ndarray, after: np.ndarray, roi: Mask | None = None, max_area_px: int = 0
) -> list[Region]:
    """The regions that differ between two frames of the same size, within roi, largest first;
    with max_area_px, none larger than that (something far larger than a block, like the drone's
    body, is not the block)."""
    diff = cv2.absdiff(before, after)
    if diff.ndim == 3:
        diff = diff.max(axis=2)
    mask = (diff > DIFF_THRESHOLD).astype(np.uint8)
    if roi is not None:
        mask &= roi.astype(np.uint8)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(_cleaned(mask))
    regions = []
    for i in sorted(range(1, count), key=lambda i: -int(stats[i, cv2.CC_STAT_AREA])):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if not max_area_px or area <= max_area_px:
            u, v = centroids[i]
            regions.append(Region(labels == i, (float(u), float(v)), area))
    return regions


def _cleaned(mask: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """A changed mask without specks and pinholes: what a change region is made of."""
    opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return np.asarray(cv2.morphologyEx(opened, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)), np.uint8)


def changed_region(
    before: np.ndarray, after: np.ndarray, roi: Mask | None = None, max_area_px: int = 0
) -> Region | None:
    """The largest of changed_regions, or None."""
    regions = changed_regions(before, after, roi, max_area_px)
    return regions[0] if regions else None


def pad_roi(camera: PadCamera, layout: PadLayout, shape: tuple[int, ...], levels: int = 3) -> Mask:
    """Where in the image a block on the grid can appear, stacked up to `levels` high, and one
    that lands just off it: the printed pad out to the gap before its corner tags. A block whose
    centre is a little off the grid changes all of that; cut at the grid's edge, its change is a
    sliver, like one of a block resting on its neighbour."""
    g, s, h = layout.tag_gap_m, layout.size_m, levels * layout.block_m
    corners = [(x, y, z) for x in (-g, s + g) for y in (-g, s + g) for z in (0.0, h)]
    return _hull_mask(camera.project(corners), shape)


# --- from a pixel to a pad point ------------------------------------------------------------------


def by_homography(image_to_pad: Floats, pixel: tuple[float, float]) -> tuple[float, float]:
    point = cv2.perspectiveTransform(np.array([[pixel]], np.float64), image_to_pad)
    return float(point[0, 0, 0]), float(point[0, 0, 1])


def by_interpolation(
    tag_pixels: Mapping[int, tuple[float, float]], layout: PadLayout, pixel: tuple[float, float]
) -> tuple[float, float] | None:
    """The paper's mapping: the pixel's place inside the quadrilateral of the four tag centres,
    found by inverting the bilinear blend of its corners, then the same place between the tags'
    pad positions. None without all four tags."""
    if not all(i in tag_pixels for i in range(4)):
        return None
    p00, p10, p11, p01 = (np.asarray(tag_pixels[i], np.float64) for i in range(4))
    target = np.asarray(pixel, np.float64)
    s = t = 0.5
    for _ in range(20):  # Newton's method on the bilinear map; it converges in a few steps.
        blend = (1 - s) * (1 - t) * p00 + s * (1 - t) * p10 + s * t * p11 + (1 - s) * t * p01
        d_s = (1 - t) * (p10 - p00) + t * (p11 - p01)
        d_t = (1 - s) * (p01 - p00) + s * (p11 - p10)
        jacobian = np.column_stack([d_s, d_t])
        step = np.linalg.solve(jacobian, target - blend)
        s, t = s + step[0], t + step[1]
        if abs(step).max() < 1e-9:
            break
    centres = layout.tag_centres_m()
    (x0, y0), (x1, y1) = centres[0], centres[2]
    return float(x0 + s * (x1 - x0)), float(y0 + t * (y1 - y0))


def height_corrected(point_m: tuple[float, float], camera_m: Floats, height_m: float) -> tuple[float, float]:
    """The pad point under a point `height_m` up, whose image meets the pad plane at `point_m`."""
    keep = (camera_m[2] - height_m) / camera_m[2]
    return (
        float(camera_m[0] + (point_m[0] - camera_m[0]) * keep),
        float(camera_m[1] + (point_m[1] - camera_m[1]) * keep),
    )


# --- stacked or behind ----------------------------------------------------------------------------


def block_area_px(
    camera: PadCamera, layout: PadLayout, cell: Cell, shape: tuple[int, ...], level: int = 0
) -> int:
    """The image area of a lone block resting in a cell, at a level."""
    return int(block_mask(camera, layout, Block(*layout.cell_centre_m(cell), level), shape).sum())


def paper_level(
    point_m: tuple[float, float],
    area_px: int,
    lone_block_px: int,
    heights: Mapping[Cell, int],
    layout: PadLayout,
    distance_cells: float = PAPER_DISTANCE_CELLS,
    area_fraction: float = PAPER_AREA_FRACTION,
) -> Placement:
    """The paper's rule: a change close to an occupied cell and smaller than a lone block's (a
    block's top on another's top changes nothing) is a block stacked there; any other is a block
    in the cell under the point, behind its neighbour or not."""
    occupied = [c for c, h in heights.items() if h > 0]
    if occupied:
        nearest = min(occupied, key=lambda c: _distance_cells(point_m, c, layout))
        close = _distance_cells(point_m, nearest, layout) < distance_cells
        if close and area_px < area_fraction * lone_block_px:
            return Placement(nearest, heights[nearest], 1.0)
    here = layout.cell_at(*point_m)
    return Placement(here, heights.get(here, 0) if here else 0, 1.0)


@dataclass(frozen=True)
class Block:
    """A block vision believes is on the pad: its centre on the pad, as vision measured it when
    the block landed (or its cell's centre when vision never saw it land), and its level."""

    x_m: float
    y_m: float
    level: int
    yaw_deg: float = 0.0

    def centre(self, layout: PadLayout) -> Floats:
        return np.array([self.x_m, self.y_m, (self.level + 0.5) * layout.block_m])

    def moved(self, x_m: float, y_m: float, yaw_deg: float | None = None) -> Block:
        return Block(x_m, y_m, self.level, self.yaw_deg if yaw_deg is None else yaw_deg)


def believed_blocks(
    heights: Mapping[Cell, int], measured: Mapping[tuple[Cell, int], Block], layout: PadLayout
) -> list[Block]:
    """Every block of a belief in heights per cell, each as it was measured or else square at its
    cell's centre."""
    return [
        measured.get((cell, level)) or Block(*layout.cell_centre_m(cell), level)
        for cell, height in heights.items()
        for level in range(height)
    ]


@dataclass(frozen=True)
class OtherView:
    """Another camera's view of the same drop-off: its pose on the pad, its frame before, and what
    changed in it between before and after (a mask of the whole frame)."""

    camera: PadCamera
    before: np.ndarray
    changed: Mask


def classify(
    region: Region,
    before: np.ndarray,
    camera: PadCamera,
    layout: PadLayout,
    blocks: Sequence[Block],
    point_m: tuple[float, float],
    lone_block_px: int,
    small_fraction: float = STACK_SMALL_FRACTION,
    others: Sequence[OtherView] = (),
) -> Placement:
    """Where the new block rests, from the shape of the change it made; before is the frame the
    change was found against, and point_m the change's centroid through the pad plane's
    homography.

    Seen from above, a block set on another changes only the thin outline where the two differ:
    a change smaller than any block in the cell behind makes, half hidden as that is, is a block
    resting on one near it, found by trying positions on each. Any other change is tried as a
    block on the pad and as one on each block near it: each position is moved until the
    centroid of the change it would make (those of its faces that differ from the frame before,
    less what nearer blocks hide) meets the observed one, and turned to the yaw that overlaps it
    best. A fit where the block would pass through a block vision knows, or rest on nothing,
    loses overlap for how far it would have to move; the best fit wins.

    Each other view scores every fit by how the change that block would make in it overlaps the
    change it saw, and a fit's overlap is then the mean over the views: a block one level up and
    one a few millimetres further along this camera's line of sight make different changes in a
    view from the side."""
    window = _Window.around(region, before, camera, layout, blocks)
    observed = window.crop(region.mask)
    target = _centroid(observed)
    if target is None:
        return Placement(None, 0, 0.0)
    tops = _tops(blocks, layout)
    b = layout.block_m
    near = height_corrected(point_m, camera.centre_m, HEIGHT_AT * b)
    nearby = [
        t for t in tops if np.hypot(t.x_m - near[0], t.y_m - near[1]) <= STACK_SEARCH_CELLS * layout.cell_m
    ]
    on_a_block = region.area_px < small_fraction * lone_block_px and bool(nearby)
    if on_a_block:
        fits = [window.search(observed, top) for top in nearby]
    else:
        fits = [window.fit(observed, target, Block(*near, 0))]
        for top in nearby:
            fits.append(window.fit(observed, target, Block(top.x_m, top.y_m, top.level + 1)))
            fits.append(window.search(observed, top))
    if others:
        fits = _judged_by_every_view(fits, others, layout, blocks)
    per_m = 0.0 if on_a_block else IMPLAUSIBLE_PER_M
    block, iou = max(fits, key=lambda f: f[1] - per_m * _implausibility(f[0], blocks, b))
    return Placement(layout.cell_at(block.x_m, block.y_m), block.level, iou, block)


def _judged_by_every_view(
    fits: Sequence[tuple[Block, float]],
    others: Sequence[OtherView],
    layout: PadLayout,
    blocks: Sequence[Block],
) -> list[tuple[Block, float]]:
    """Each fit with its overlap averaged over this view and the others."""
    totals = [iou for _, iou in fits]
    for view in others:
        window = _Window.over([block for block, _ in fits], view, layout, blocks)
        observed = window.crop(view.changed)
        for i, (block, _) in enumerate(fits):
            totals[i] += window.overlap(observed, block)
    return [(block, total / (1 + len(others))) for (block, _), total in zip(fits, totals, strict=True)]


def _tops(blocks: Sequence[Block], layout: PadLayout) -> list[Block]:
    """The blocks with none resting on them."""
    half = layout.block_m / 2
    return [
        block
        for block in blocks
        if not any(
            o.level == block.level + 1 and abs(o.x_m - block.x_m) < half and abs(o.y_m - block.y_m) < half
            for o in blocks
        )
    ]


def _implausibility(new: Block, blocks: Sequence[Block], block_m: float) -> float:
    """How far, in metres, a block would have to move to rest where it is: out of the blocks at its
    level, beyond what their yaw and measurement allow, and, off the pad, onto a block below (or
    across two that it overlaps on either side)."""
    deepest = max(
        (
            min(block_m - abs(new.x_m - o.x_m), block_m - abs(new.y_m - o.y_m))
            for o in blocks
            if o.level == new.level
        ),
        default=0.0,
    )
    out = max(0.0, deepest - OVERLAP_ALLOWED_M)
    if new.level == 0:
        return out
    below = [o for o in blocks if o.level == new.level - 1]
    under = [o for o in below if abs(new.x_m - o.x_m) < block_m and abs(new.y_m - o.y_m) < block_m]
    bridged = any(
        (a.x_m - new.x_m) * (c.x_m - new.x_m) < 0 or (a.y_m - new.y_m) * (c.y_m - new.y_m) < 0
        for i, a in enumerate(under)
        for c in under[i + 1 :]
    )
    short = min(
        (max(abs(new.x_m - o.x_m), abs(new.y_m - o.y_m)) - SUPPORT_REACH_M for o in below), default=block_m
    )
    return out + (0.0 if bridged else max(0.0, short))


def _centroid(mask: Mask) -> tuple[float, float] | None:
    ys, xs = np.nonzero(mask)
    return (float(xs.mean()), float(ys.mean())) if xs.size else None


class _Window:
    """Block images drawn in a crop of the frame around a changed region, each drawn once."""

    def __init__(
        self,
        camera: PadCamera,
        layout: PadLayout,
        box: tuple[int, int, int, int],
        before: np.ndarray | None = None,
        known: Sequence[Block] = (),
    ) -> None:
        self.camera, self.layout, self.box = camera, layout, box
        self.known = list(known)
        """The blocks already there: they may hide a new one, and show the colour of its faces."""
        x0, y0, x1, y1 = box
        self._before = None if before is None else before[y0:y1, x0:x1].astype(np.int16)
        self._drawn: dict[tuple[float, float, int, float, tuple[int, ...]], Mask] = {}
        self._faces: dict[tuple[float, float, int, float], npt.NDArray[np.uint8]] = {}
        self._colours: dict[int, Floats] | None = None

    @classmethod
    def around(
        cls, region: Region, before: np.ndarray, camera: PadCamera, layout: PadLayout, known: Sequence[Block]
    ) -> _Window:
        ys, xs = np.nonzero(region.mask)
        reach = 3 * block_side_px(camera, layout)
        h, w = region.mask.shape
        x0, y0 = max(int(xs.min() - reach), 0), max(int(ys.min() - reach), 0)
        box = (x0, y0, min(int(xs.max() + reach), w), min(int(ys.max() + reach), h))
        return cls(camera, layout, box, before, known)

    @classmethod
    def over(
        cls, candidates: Sequence[Block], view: OtherView, layout: PadLayout, known: Sequence[Block]
    ) -> _Window:
        """A window of another view around where every candidate block's image would lie."""
        corners = [c for block in candidates for h in (-1, 1) for c in _corners(block, layout, h)]
        pixels = view.camera.project(corners)
        reach = block_side_px(view.camera, layout)
        h, w = view.changed.shape
        x0, y0 = (max(int(v - reach), 0) for v in pixels.min(axis=0))
        x1, y1 = pixels.max(axis=0) + reach
        return cls(view.camera, layout, (x0, y0, min(int(x1), w), min(int(y1), h)), view.before, known)

    def crop(self, mask: Mask) -> Mask:
        x0, y0, x1, y1 = self.box
        return mask[y0:y1, x0:x1]

    def fit(self, observed: Mask, target: tuple[float, float], start: Block) -> tuple[Block, float]:
        """The block, from start, whose change's centroid meets the target, turned to the yaw whose
        change overlaps the observed one best, and that overlap (IoU)."""
        block = self._centre_on(target, start)
        block = max(
            (block.moved(block.x_m, block.y_m, yaw) for yaw in YAWS_DEG),
            key=lambda turned: self.overlap(observed, turned),
        )
        block = self._centre_on(target, block)
        return block, self.overlap(observed, block)

    def search(self, observed: Mask, support: Block) -> tuple[Block, float]:
        """The block resting on support whose change overlaps the observed one best, and that
        overlap (IoU): on a coarse grid around square on it, then a fine one."""
        best = (Block(support.x_m, support.y_m, support.level + 1, support.yaw_deg), -1.0)
        for step, reach in ON_TOP_GRIDS_M:
            around = best[0]
            for dx in np.arange(-reach, reach + step / 2, step):
                for dy in np.arange(-reach, reach + step / 2, step):
                    block = around.moved(around.x_m + dx, around.y_m + dy)
                    iou = self.overlap(observed, block)
                    if iou > best[1]:
                        best = (block, iou)
        return best

    def _centre_on(self, target: tuple[float, float], block: Block) -> Block:
        for _ in range(FIT_STEPS):
            seen = _centroid(self.change(block))
            if seen is None:
                break
            dx, dy = self.pad_step(block, (target[0] - seen[0], target[1] - seen[1]))
            block = block.moved(block.x_m + dx, block.y_m + dy)
            if abs(dx) + abs(dy) < 2e-4:
                break
        return block

    def overlap(self, observed: Mask, block: Block) -> float:
        predicted = self.change(block)
        union = int((predicted | observed).sum())
        return int((predicted & observed).sum()) / union if union else 0.0

    def change(self, block: Block) -> Mask:
        """Where a new block would change the image: each face of it that nearer blocks leave in
        view, where its colour differs from the frame before (all of a face whose colour no known
        block shows); cleaned as an observed change is."""
        faces = self._face_image(block)
        changed = (faces > 0) & ~self._nearer(block)
        if self._before is not None:
            for face, colour in self._face_colours().items():
                here = changed & (faces == face)
                if here.any():
                    seen = self._before[here].reshape(int(here.sum()), -1)
                    changed[here] = np.abs(seen - colour).max(axis=1) > DIFF_THRESHOLD
        return _cleaned(changed.astype(np.uint8)).astype(bool)

    def _face_colours(self) -> dict[int, Floats]:
        """The colour, in the frame before, of each kind of face (TOP_FACE, or a side by the way
        it faces) on the known blocks, away from their edges."""
        if self._colours is None:
            assert self._before is not None
            painted = np.zeros(self._before.shape[:2], np.uint8)
            eye = self.camera.centre_m
            for other in sorted(
                self.known, key=lambda o: -float(np.linalg.norm(o.centre(self.layout) - eye))
            ):
                faces = self._face_image(other)
                painted[faces > 0] = faces[faces > 0]
            self._colours = {}
            for face in range(TOP_FACE, TOP_FACE + 5):
                inside = cv2.erode((painted == face).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
                count = int(inside.sum())
                if count >= MIN_FACE_PX:
                    self._colours[face] = np.median(self._before[inside].reshape(count, -1), axis=0)
        return self._colours

    def _face_image(self, block: Block) -> npt.NDArray[np.uint8]:
        """The faces of a block the camera sees, each pixel labelled with its face: TOP_FACE, or a
        side by the pad direction it faces (TOP_FACE + 1 to 4 for +x, +y, -x, -y)."""
        key = (round(block.x_m, 5), round(block.y_m, 5), block.level, round(block.yaw_deg, 2))
        if key not in self._faces:
            x0, y0, x1, y1 = self.box
            image = np.zeros((y1 - y0, x1 - x0), np.uint8)
            for face, corners in _visible_faces(block, self.layout, self.camera.centre_m):
                image[_hull_mask(self.camera.project(corners) - (x0, y0), image.shape)] = face
            self._faces[key] = image
        return self._faces[key]

    def pad_step(self, block: Block, pixels: tuple[float, float]) -> tuple[float, float]:
        """The pad move of a block's centre that moves its image by pixels."""
        x, y, z = block.centre(self.layout)
        d = 0.001
        ends = self.camera.project([(x, y, z), (x + d, y, z), (x, y + d, z)])
        jacobian = np.column_stack([ends[1] - ends[0], ends[2] - ends[0]]) / d
        step = np.linalg.solve(jacobian, np.asarray(pixels))
        limit = self.layout.cell_m / 2
        return float(np.clip(step[0], -limit, limit)), float(np.clip(step[1], -limit, limit))

    def _nearer(self, block: Block) -> Mask:
        """The image of every known block nearer the camera than the given one."""
        eye = self.camera.centre_m
        centre = block.centre(self.layout)
        mine = np.linalg.norm(centre - eye)
        x0, y0, x1, y1 = self.box
        hidden = np.zeros((y1 - y0, x1 - x0), bool)
        for other in self.known:
            at = other.centre(self.layout)
            close = np.abs(at[:2] - centre[:2]).max() <= 2.5 * self.layout.cell_m
            if close and np.linalg.norm(at - eye) < mine:
                hidden |= self._cube(other, (-1, 1))
        return hidden

    def _cube(self, block: Block, faces: tuple[int, ...]) -> Mask:
        """The filled image of a block's corners at the given heights (-1 bottom, 1 top)."""
        key = (round(block.x_m, 5), round(block.y_m, 5), block.level, round(block.yaw_deg, 2), faces)
        if key not in self._drawn:
            x0, y0, x1, y1 = self.box
            corners = [corner for h in faces for corner in _corners(block, self.layout, h)]
            self._drawn[key] = _hull_mask(self.camera.project(corners) - (x0, y0), (y1 - y0, x1 - x0))
        return self._drawn[key]


def _corners(block: Block, layout: PadLayout, height: int) -> list[Floats]:
    """A block's four corners at a height (-1 bottom, 1 top), in order around it."""
    half = layout.block_m / 2
    c, s = np.cos(np.radians(block.yaw_deg)), np.sin(np.radians(block.yaw_deg))
    centre = block.centre(layout)
    return [
        centre + np.array([(a * c - b * s) * half, (a * s + b * c) * half, height * half])
        for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]


def _visible_faces(block: Block, layout: PadLayout, eye_m: Floats) -> list[tuple[int, list[Floats]]]:
    """The faces of a block that face the camera, each as its label and its corners."""
    bottom, top = _corners(block, layout, -1), _corners(block, layout, 1)
    faces = [(TOP_FACE, top)]
    centre = block.centre(layout)
    for i in range(4):
        j = (i + 1) % 4
        middle = (top[i] + top[j] + bottom[i] + bottom[j]) / 4
        normal = middle - centre
        normal[2] = 0.0
        if (eye_m - middle) @ normal > 0:
            heading = round(float(np.degrees(np.arctan2(normal[1], normal[0]))) / 90.0) % 4
            faces.append((TOP_FACE + 1 + heading, [bottom[i], bottom[j], top[j], top[i]]))
    return faces


def block_side_px(camera: PadCamera, layout: PadLayout) -> float:
    """About how many pixels a block's side spans, at the middle of the pad."""
    mid = layout.size_m / 2
    ends = camera.project([(mid, mid, 0.0), (mid + layout.block_m, mid, 0.0)])
    return float(np.linalg.norm(ends[1] - ends[0]))


def block_mask(
    camera: PadCamera,
    layout: PadLayout,
    block: Block,
    shape: tuple[int, ...],
    box: tuple[int, int, int, int] | None = None,
) -> Mask:
    """Where a block's image lies in a frame of this shape, or in a crop of it (x0, y0, x1, y1)."""
    window = _Window(camera, layout, box or (0, 0, shape[1], shape[0]))
    return window._cube(block, (-1, 1))


def _hull_mask(pixels: Floats, shape: tuple[int, ...]) -> Mask:
    mask = np.zeros(shape[:2], np.uint8)
    hull = cv2.convexHull(np.round(pixels * 16).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_8, 4)
    return mask.astype(bool)


def _distance_cells(point_m: tuple[float, float], cell: Cell, layout: PadLayout) -> float:
    x, y = layout.cell_centre_m(cell)
    return float(np.hypot(point_m[0] - x, point_m[1] - y) / layout.cell_m)
