"""Vision's pure logic on frames rendered here, through JPEG as the sim publishes them, with no
physics, bus or actor: the pad's homography from its tags (pad.py), where a new block landed and
at what level (state.py), and whether a belief of the whole pad matches a frame (verify.py).

The projective renderer draws blocks as boxes where these tests put them, so the truth is known
exactly: a block square in its cell, resting on the pad or on the block under it."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import pytest

from llmdrone.actors.vision.pad import PadFinder, decode_jpeg, occupied_cells, rectify
from llmdrone.actors.vision.state import (
    Block,
    PadCamera,
    block_area_px,
    by_homography,
    changed_regions,
    classify,
    pad_roi,
)
from llmdrone.actors.vision.verify import verify
from llmdrone.schemas.messages import Cell
from llmdrone.schemas.pad import PadLayout, PadPlacement
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import BLOCK_RGB
from llmdrone.sim.render import Box, Renderer

LAYOUT = PadLayout(cells=6)
CAMERA = SimCamera.over(LAYOUT, 640, 480)
"""Small frames: a block's image is still about 25 pixels a side."""
B = LAYOUT.block_m


def block(cell: Cell, level: int = 0, layout: PadLayout = LAYOUT) -> Box:
    """A block square in a cell, resting on the pad (level 0) or on the block under it."""
    x, y = layout.cell_centre_m(cell)
    return Box((x, y, (level + 0.5) * layout.block_m), (0.0, 0.0, 0.0, 1.0), (B, B, B), BLOCK_RGB)


def stacks(heights: dict[Cell, int]) -> list[Box]:
    return [block(cell, level) for cell, height in heights.items() for level in range(height)]


def frame(renderer: Renderer, boxes: Sequence[Box]) -> np.ndarray:
    """A BGR frame as vision decodes it from the sim's JPEG."""
    image = decode_jpeg(renderer.render_jpeg(boxes))
    assert image is not None
    return image


def pad_camera(camera: SimCamera) -> PadCamera:
    """The camera in the pad's frame, which is the world's for a pad at the origin."""
    rotation, translation = camera.extrinsics()
    return PadCamera(camera.intrinsics(), np.zeros(0), rotation, translation)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(LAYOUT, CAMERA)


@pytest.fixture(scope="module")
def empty(renderer: Renderer) -> np.ndarray:
    return frame(renderer, [])


def pad_points(layout: PadLayout) -> Iterable[tuple[float, float]]:
    """The grid's corners and a few cell centres."""
    s = layout.size_m
    yield from [(0.0, 0.0), (s, 0.0), (s, s), (0.0, s)]
    yield from (layout.cell_centre_m(c) for c in [(0, 0), (2, 3), (5, 1), (4, 5)])


# --- pad.py: the pad by its tags ------------------------------------------------------------------


def test_the_pads_homography_from_its_tags_maps_pixels_onto_the_pad(empty: np.ndarray) -> None:
    pose = PadFinder(LAYOUT).find(empty)
    assert pose is not None and pose.tags_seen == [0, 1, 2, 3]
    for tag, (x, y) in LAYOUT.tag_centres_m().items():
        expected = CAMERA.project([(x, y, 0.0)])[0]
        assert np.hypot(*(np.asarray(pose.tag_px[tag]) - expected)) < 1.0, f"tag {tag}'s centre"
    for point in pad_points(LAYOUT):
        pixel = CAMERA.project([(*point, 0.0)])[0]
        seen = by_homography(pose.image_to_pad, (float(pixel[0]), float(pixel[1])))
        assert np.hypot(seen[0] - point[0], seen[1] - point[1]) < 0.0005, (point, seen)


def test_a_pad_moved_and_turned_in_the_world_is_still_read_in_its_own_frame() -> None:
    """The homography maps onto the pad's own frame, whatever its place in the world: a cell
    is the same cell wherever the pad lies."""
    placed = PadPlacement(x_m=0.012, y_m=-0.008, yaw_deg=7.0)
    image = frame(Renderer(LAYOUT, CAMERA, pad_pose=placed), [])
    pose = PadFinder(LAYOUT).find(image)
    assert pose is not None and pose.tags_seen == [0, 1, 2, 3]
    for point in pad_points(LAYOUT):
        pixel = CAMERA.project([(*placed.to_world(*point), 0.0)])[0]
        seen = by_homography(pose.image_to_pad, (float(pixel[0]), float(pixel[1])))
        assert np.hypot(seen[0] - point[0], seen[1] - point[1]) < 0.0005, (point, seen)
    # The control: read as if the pad were at the origin, the same pixels miss by millimetres.
    pixel = CAMERA.project([(*placed.to_world(LAYOUT.size_m, LAYOUT.size_m), 0.0)])[0]
    unplaced = CAMERA.project([(LAYOUT.size_m, LAYOUT.size_m, 0.0)])[0]
    assert np.hypot(*(pixel - unplaced)) > 5


def test_a_tag_hidden_from_the_camera_leaves_no_pad(renderer: Renderer) -> None:
    x, y = LAYOUT.tag_centres_m()[2]
    cover = Box((x, y, 0.03), (0.0, 0.0, 0.0, 1.0), (0.04, 0.04, 0.01), (38, 38, 46))
    assert PadFinder(LAYOUT).find(frame(renderer, [cover])) is None
    beside = Box((x + 0.06, y + 0.06, 0.03), (0.0, 0.0, 0.0, 1.0), (0.04, 0.04, 0.01), (38, 38, 46))
    assert PadFinder(LAYOUT).find(frame(renderer, [beside])) is not None, "the same box, off the tag"


def test_the_rectified_pad_shows_each_block_in_its_cell(renderer: Renderer, empty: np.ndarray) -> None:
    pose = PadFinder(LAYOUT).find(empty)
    assert pose is not None
    assert occupied_cells(rectify(empty, pose, LAYOUT), LAYOUT) == []
    cells = [(0, 0), (2, 3), (5, 1), (4, 5)]
    image = frame(renderer, [block(c) for c in cells])
    assert occupied_cells(rectify(image, pose, LAYOUT), LAYOUT) == sorted(cells)


# --- state.py: where a new block landed -----------------------------------------------------------


def located(renderer: Renderer, before: dict[Cell, int], cell: Cell, level: int) -> tuple[Cell | None, int]:
    """Where classify puts a block added at (cell, level) to a pad holding `before`, from the
    change between the two frames, as the vision actor judges a drop-off."""
    old = frame(renderer, stacks(before))
    new = frame(renderer, [*stacks(before), block(cell, level)])
    camera = pad_camera(CAMERA)
    pose = PadFinder(LAYOUT).find(new)
    assert pose is not None
    lone_px = block_area_px(camera, LAYOUT, (3, 3), new.shape)
    regions = changed_regions(old, new, pad_roi(camera, LAYOUT, new.shape), 4 * lone_px)
    assert len(regions) == 1, f"one block, one change: {[r.area_px for r in regions]}"
    (region,) = regions
    point = by_homography(pose.image_to_pad, region.centroid_px)
    known = [Block(*LAYOUT.cell_centre_m(c), lv) for c, h in before.items() for lv in range(h)]
    placement = classify(region, old, camera, LAYOUT, known, point, lone_px)
    assert placement.block is not None and placement.score > 0.4, placement
    if placement.cell == cell:
        x, y = LAYOUT.cell_centre_m(cell)
        assert np.hypot(placement.block.x_m - x, placement.block.y_m - y) < 0.003, placement.block
    return placement.cell, placement.level


def test_frames_that_do_not_differ_have_no_changed_region(empty: np.ndarray) -> None:
    assert changed_regions(empty, empty.copy()) == []


def test_a_changed_region_larger_than_allowed_is_not_a_block(renderer: Renderer, empty: np.ndarray) -> None:
    after = frame(renderer, [block((2, 3))])
    (region,) = changed_regions(empty, after)
    assert changed_regions(empty, after, max_area_px=region.area_px - 1) == []
    (kept,) = changed_regions(empty, after, max_area_px=region.area_px)
    assert (kept.area_px, kept.centroid_px) == (region.area_px, region.centroid_px)
    assert region.mask.sum() == region.area_px


@pytest.mark.parametrize("cell", [(0, 0), (2, 3), (5, 4)])
def test_a_block_added_in_a_cell_is_located_in_that_cell_at_level_0(renderer: Renderer, cell: Cell) -> None:
    assert located(renderer, {}, cell, 0) == (cell, 0)


@pytest.mark.parametrize(
    ("added", "level", "why"),
    [
        ((2, 3), 1, "set on the block"),
        ((2, 4), 0, "in the cell behind it, which the block in front half hides"),
        ((2, 2), 0, "in the cell in front of it"),
    ],
)
def test_a_block_beside_or_on_another_is_told_apart_by_its_level(
    renderer: Renderer, added: Cell, level: int, why: str
) -> None:
    assert located(renderer, {(2, 3): 1}, added, level) == (added, level), why


# --- verify.py: does the whole pad hold a belief? -------------------------------------------------

PAD = {(1, 1): 1, (4, 3): 1, (2, 4): 1}


@pytest.fixture(scope="module")
def pad_frame(renderer: Renderer) -> np.ndarray:
    return frame(renderer, stacks(PAD))


def test_a_belief_that_matches_the_frame_agrees(pad_frame: np.ndarray) -> None:
    assert verify(pad_frame, pad_camera(CAMERA), LAYOUT, PAD) == []


@pytest.mark.parametrize(
    ("belief", "doubts"),
    [
        ({**PAD, (5, 0): 1}, [((5, 0), "missing", 0)]),
        ({(1, 1): 1, (4, 3): 1}, [((2, 4), "extra", 1)]),
        ({(1, 1): 1, (4, 3): 1, (3, 4): 1}, [((2, 4), "extra", 1), ((3, 4), "missing", 0)]),
        ({**PAD, (4, 3): 2}, [((4, 3), "height", 1)]),
        ({}, [((1, 1), "extra", 1), ((2, 4), "extra", 1), ((4, 3), "extra", 1)]),
    ],
    ids=["a block not there", "a block not believed", "a block in the next cell", "a stack too high", "none"],
)
def test_a_belief_the_frame_does_not_bear_out_is_doubted_where_it_differs(
    pad_frame: np.ndarray, belief: dict[Cell, int], doubts: list[tuple[Cell, str, int]]
) -> None:
    found = verify(pad_frame, pad_camera(CAMERA), LAYOUT, belief)
    assert [(d.cell, d.kind, d.seen) for d in found] == doubts, found


def test_a_stack_of_two_is_seen_as_believed_and_one_of_three_is_doubted(renderer: Renderer) -> None:
    """Alone on the pad, a stack's top lies farther from the point under the camera the higher
    it is, and it shows more of its sides."""
    image = frame(renderer, stacks({(3, 2): 2}))
    camera = pad_camera(CAMERA)
    assert verify(image, camera, LAYOUT, {(3, 2): 2}) == []
    found = verify(image, camera, LAYOUT, {(3, 2): 3})
    assert [(d.cell, d.kind, d.seen) for d in found] == [((3, 2), "height", 2)], found
