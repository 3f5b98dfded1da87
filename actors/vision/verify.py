"""Does the pad look as it would with exactly these blocks on it?

A belief (blocks per cell) is drawn into the frame through the camera's pose: each block as the
image of a cube in its cell at its level, moved (up to TOLERANCE_M from the cell's centre) to
where its image best fits the block-coloured pixels. Then three things are looked for:

- a believed block that is not there: of the part of its image that no nearer believed block
  covers, too little shows a block's colour;
- a block that is not believed: block-coloured pixels farther than TOLERANCE_M from every
  believed block's image, as many as a good share of a block's image;
- a block in a cell believed empty: of the image a block square in that cell would have, the
  part no believed block covers mostly shows a block's colour (between two believed neighbours
  that stand off towards it, such a block adds too little area beyond theirs to be seen above);
- a stack of another height: a cell whose image fits one block more, or one fewer, clearly
  better. A block's top one level up lies farther from the point under the camera and shows
  more of its sides.

This settles what a view from above can: a block in the next cell against one stacked on its
neighbour (their images lie a cell apart), a block gone, a block left over, a stack one higher.
A believed block whose own part of the image is too small to judge (under another, seen from
straight above) is judged only through its stack's height.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import msgspec
import numpy as np

from llmdrone.actors.vision.pad import block_pixels
from llmdrone.actors.vision.state import Block, Mask, PadCamera, block_mask, block_side_px, pad_roi
from llmdrone.schemas.messages import Cell, CellDoubt
from llmdrone.schemas.pad import PadLayout

TOLERANCE_M = 0.006
"""How far a block may rest from its cell's centre and still be the believed block."""
FIT_STEP_M = 0.0015
"""The grid a believed block's position is fitted on."""
SHOWN_AT_LEAST = 0.35
"""A believed block is there when at least this share of its own part of the image shows a
block's colour."""
JUDGED_FROM = 0.15
"""A believed block whose own part of the image is smaller than this share of a lone block's
image is hidden, and judged only through its stack's height."""
EXTRA_FROM = 0.3
"""Block-coloured pixels beyond every believed block, as many as this share of a block's image,
are a block not believed."""
HEIGHT_GAIN = 0.25
"""A stack of another height is seen when it fits the image better by this share of a block's
image."""
CONFIRMED_FROM = 0.08
"""A cell's top block is confirmed only when it fits the image better than one block fewer by
this share of a block's image. Staged in the sim, a true stack of two alone fits better by 0.06
to 0.23, and one with neighbours on every side by 0.0 to 0.07; a believed stack of two that is
one block, with neighbours, by -0.08 to 0.03: from one view the second kind is not settled."""

Key = tuple[Cell, int]


class _Scene:
    """The believed blocks' images in one frame, each fitted to the block-coloured pixels."""

    def __init__(self, observed: Mask, camera: PadCamera, layout: PadLayout, tolerance_m: float) -> None:
        self.observed, self.camera, self.layout = observed, camera, layout
        self.tolerance_m = tolerance_m
        self._images: dict[Key, Mask] = {}
        self._blocks: dict[Key, Block] = {}

    def block(self, cell: Cell, level: int) -> Block:
        """The block of a cell and level, where its image fits best within tolerance_m of the
        cell's centre."""
        key = (cell, level)
        if key not in self._blocks:
            x, y = self.layout.cell_centre_m(cell)
            box = self._box(cell, level)
            x0, y0, x1, y1 = box
            seen = self.observed[y0:y1, x0:x1]
            reach = self.tolerance_m
            steps = np.arange(-reach, reach + FIT_STEP_M / 2, FIT_STEP_M) if reach else np.zeros(1)

            def fit(block: Block) -> int:
                mine = block_mask(self.camera, self.layout, block, seen.shape, box)
                return 2 * int((mine & seen).sum()) - int(mine.sum())

            candidates = [Block(x + dx, y + dy, level) for dx in steps for dy in steps]
            self._blocks[key] = max(candidates, key=fit)
        return self._blocks[key]

    def image(self, cell: Cell, level: int) -> Mask:
        key = (cell, level)
        if key not in self._images:
            self._images[key] = block_mask(
                self.camera, self.layout, self.block(cell, level), self.observed.shape
            )
        return self._images[key]

    def stack(self, cell: Cell, height: int) -> Mask:
        out = np.zeros(self.observed.shape, bool)
        for level in range(height):
            out |= self.image(cell, level)
        return out

    def _box(self, cell: Cell, level: int) -> tuple[int, int, int, int]:
        """The crop where the block's image can lie, wherever it fits."""
        x, y = self.layout.cell_centre_m(cell)
        reach = self.layout.block_m / 2 + self.tolerance_m
        b = self.layout.block_m
        corners = [
            (x + sx * reach, y + sy * reach, z)
            for sx in (-1, 1)
            for sy in (-1, 1)
            for z in (level * b, (level + 1) * b)
        ]
        pixels = self.camera.project(corners)
        h, w = self.observed.shape
        (u0, v0), (u1, v1) = pixels.min(axis=0), pixels.max(axis=0)
        return max(int(u0) - 2, 0), max(int(v0) - 2, 0), min(int(u1) + 3, w), min(int(v1) + 3, h)


def verify(
    image: np.ndarray, camera: PadCamera, layout: PadLayout, believed: Mapping[Cell, int]
) -> list[CellDoubt]:
    """Where this frame disagrees with a belief of blocks per cell, cell by cell; empty when it
    agrees."""
    shape = image.shape
    levels = max(believed.values(), default=0) + 2
    observed = block_pixels(image) & pad_roi(camera, layout, shape, levels)
    scene = _Scene(observed, camera, layout, TOLERANCE_M)
    lone_px = max(int(block_mask(camera, layout, Block(*layout.cell_centre_m((0, 0)), 0), shape).sum()), 1)
    # Heights, and empty cells, are judged on blocks square in their cells: a block moved to fit
    # takes up much of the difference a level makes.
    square = _Scene(observed, camera, layout, 0.0)
    covered = np.zeros(observed.shape, bool)
    for cell, height in believed.items():
        covered |= scene.stack(cell, height)
    doubts = _missing(scene, believed, lone_px)
    doubts += _extra(scene, believed, covered, lone_px)
    doubted = {d.cell for d in doubts}
    doubts += [d for d in _unbelieved(square, believed, covered, lone_px) if d.cell not in doubted]
    doubted = {d.cell for d in doubts}
    doubts += [d for d in _heights(square, believed, lone_px) if d.cell not in doubted]
    return sorted(doubts, key=lambda d: d.cell)


def _missing(scene: _Scene, believed: Mapping[Cell, int], lone_px: int) -> list[CellDoubt]:
    eye = scene.camera.centre_m
    keys = [(cell, level) for cell, height in believed.items() for level in range(height)]
    keys.sort(key=lambda k: float(np.linalg.norm(scene.block(*k).centre(scene.layout) - eye)))
    covered = np.zeros(scene.observed.shape, bool)
    doubts = []
    for cell, level in keys:  # nearest the camera first
        own = scene.image(cell, level) & ~covered
        covered |= scene.image(cell, level)
        if own.sum() >= JUDGED_FROM * lone_px and scene.observed[own].mean() < SHOWN_AT_LEAST:
            why = "no block" if level == 0 else f"no block at level {level}"
            doubts.append(CellDoubt(cell=cell, believed=believed[cell], seen=level, why=why, kind="missing"))
    return doubts


def _extra(scene: _Scene, believed: Mapping[Cell, int], covered: Mask, lone_px: int) -> list[CellDoubt]:
    """covered: every believed block's fitted image."""
    reach_px = max(1, round(TOLERANCE_M / scene.layout.block_m * block_side_px(scene.camera, scene.layout)))
    allowed = cv2.dilate(covered.astype(np.uint8), np.ones((2 * reach_px + 1,) * 2, np.uint8)).astype(bool)
    count, _, stats, centroids = cv2.connectedComponentsWithStats(
        (scene.observed & ~allowed).astype(np.uint8)
    )
    to_pad = scene.camera.plane_to_pad(scene.layout.block_m)
    doubts = []
    for i in range(1, count):
        if stats[i, cv2.CC_STAT_AREA] < EXTRA_FROM * lone_px:
            continue
        point = cv2.perspectiveTransform(np.array([[centroids[i]]], np.float64), to_pad)[0, 0]
        under = scene.layout.cell_at(float(point[0]), float(point[1]))
        if under is not None:
            count = believed.get(under, 0)
            why = "a block not believed" if not count else "more blocks than believed"
            doubts.append(CellDoubt(cell=under, believed=count, seen=count + 1, why=why, kind="extra"))
    return doubts


def _unbelieved(square: _Scene, believed: Mapping[Cell, int], covered: Mask, lone_px: int) -> list[CellDoubt]:
    """Cells believed empty whose own part of a square block's image (square: a scene of blocks
    square in their cells) mostly shows a block's colour, beyond every believed block's fitted
    image (covered)."""
    doubts = []
    n = square.layout.cells
    for cell in ((i, j) for i in range(n) for j in range(n) if not believed.get((i, j), 0)):
        own = square.image(cell, 0) & ~covered
        if own.sum() >= JUDGED_FROM * lone_px and square.observed[own].mean() >= SHOWN_AT_LEAST:
            why = "a block where none is believed"
            doubts.append(CellDoubt(cell=cell, believed=0, seen=1, why=why, kind="unbelieved"))
    return doubts


def _heights(scene: _Scene, believed: Mapping[Cell, int], lone_px: int) -> list[CellDoubt]:
    doubts = []
    for cell, height in believed.items():
        others = np.zeros(scene.observed.shape, bool)
        for other, h in believed.items():
            if other != cell:
                others |= scene.stack(other, h)
        wrong = {
            h: int(((others | scene.stack(cell, h)) ^ scene.observed).sum())
            for h in (height - 1, height, height + 1)
            if h >= 0
        }
        best = min((h for h in wrong if h >= 1), key=lambda h: wrong[h])
        if best != height and wrong[height] - wrong[best] > HEIGHT_GAIN * lone_px:
            why = f"a stack {best} high fits best"
            doubts.append(CellDoubt(cell=cell, believed=height, seen=best, why=why, kind="height"))
        elif wrong[height - 1] - wrong[height] < CONFIRMED_FROM * lone_px:
            # Its top block explains next to nothing that one fewer would not: in this view it
            # may as well not be there (a stack's top over a neighbour along the line of sight).
            why = f"this view cannot tell it from {height - 1} block(s) there"
            doubts.append(CellDoubt(cell=cell, believed=height, seen=height - 1, why=why, kind="cannot_tell"))
    return doubts


def settle(
    doubts: list[CellDoubt], other: list[CellDoubt], camera: str
) -> tuple[list[CellDoubt], list[CellDoubt]]:
    """The doubts that stand once another camera's view has judged the same belief, and those of
    the first view that it settled.

    - A doubt only that the first view cannot tell is settled where the other view has no doubt
      of that cell.
    - The other view's doubt of a stack's height stands beside the first view's: seen from the
      side, a stack shows its sides (bench/check.py: a stack believed one block short, agreed with
      from above in 15 of 26 staged pads, is agreed with in 4 once the oblique view has judged).
    - Its other doubts are left: the thresholds for a block that is or is not there were tuned
      from above, and from the side they take the floor beyond the pad, and the sides of blocks
      towards the camera, for blocks."""
    doubted = {d.cell for d in other}
    settles = [d.kind == "cannot_tell" and d.cell not in doubted for d in doubts]
    standing = [d for d, goes in zip(doubts, settles, strict=True) if not goes]
    mine = {d.cell for d in standing}
    heights = [
        msgspec.structs.replace(d, why=f"camera {camera!r}: {d.why}")
        for d in other
        if d.kind == "height" and d.cell not in mine
    ]
    settled = [
        msgspec.structs.replace(d, why=f"{d.why}; camera {camera!r} sees it as believed")
        for d, goes in zip(doubts, settles, strict=True)
        if goes
    ]
    return sorted(standing + heights, key=lambda d: d.cell), settled
