"""Real pybullet renders read by the real vision pipeline."""

import cv2
import numpy as np
import pytest

from llmdrone.actors.coordsync import cell_to_world
from llmdrone.actors.padview import PadFinder, changed_cell, decode_jpeg, rectify
from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import Misplacement
from llmdrone.sim.world import World

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def layout() -> PadLayout:
    return PadLayout(cells=6)


@pytest.fixture
def world(layout):
    w = World(layout)
    yield w
    w.close()


def fly(world: World, target, speed_m=0.01) -> None:
    while not world.move_drone_towards(target, speed_m):
        world.step()


def drop_block(world: World, layout: PadLayout, cell) -> None:
    """Pick the supply block and drop it on a cell, the way the drone actor flies."""
    sx, sy, _ = layout.supply_position_m()
    fly(world, (sx, sy, layout.block_m + DRONE_BODY_M[2] / 2 + 0.005))
    assert world.grab() == ""
    x, y, _ = cell_to_world(layout, cell)
    fly(world, (x, y, 0.3))
    fly(world, (x, y, layout.block_m + DRONE_BODY_M[2] / 2 + 0.012))
    assert world.release() == ""
    fly(world, (sx, sy, 0.3))
    for _ in range(240):
        world.step()


def snapshot(world: World, camera: SimCamera) -> np.ndarray:
    rgb = world.render(camera.width_px, camera.height_px, camera.view(), camera.projection())
    return rgb[:, :, ::-1].copy()


def test_cell_mapping(layout):
    assert layout.cell_at(0.001, 0.001) == (0, 0)
    assert layout.cell_at(layout.size_m - 0.001, 0.0) == (5, 0)
    assert layout.cell_at(-0.001, 0.0) is None
    assert layout.cell_at(*layout.cell_centre_m((4, 2))) == (4, 2)
    assert cell_to_world(layout, (1, 2), (1.0, 2.0, 0.5)) == pytest.approx((1.09, 2.15, 0.5))


def test_vision_finds_the_pad_by_its_tags(world, layout):
    pose = PadFinder(layout).find(snapshot(world, SimCamera.over(layout)))
    assert pose is not None and pose.tags_seen == [0, 1, 2, 3]


@pytest.mark.parametrize("cell", [(0, 0), (5, 5), (2, 3), (5, 0)])
def test_vision_sees_the_cell_a_block_landed_in(world, layout, cell):
    camera = SimCamera.over(layout)
    finder = PadFinder(layout)
    before = snapshot(world, camera)
    drop_block(world, layout, cell)
    after = snapshot(world, camera)
    assert world.block_cells() == [cell]
    pose = finder.find(after)
    assert pose is not None
    seen, area = changed_cell(rectify(before, pose, layout), rectify(after, pose, layout), layout)
    assert seen == cell, f"vision saw {seen} ({area} px) for a block in {cell}"


def test_no_change_means_no_cell(world, layout):
    camera = SimCamera.over(layout)
    image = snapshot(world, camera)
    pose = PadFinder(layout).find(image)
    assert pose is not None
    view = rectify(image, pose, layout)
    assert changed_cell(view, view.copy(), layout) == (None, 0)


def test_corrupt_frames_are_not_images():
    assert decode_jpeg(b"not a jpeg") is None
    assert decode_jpeg(b"") is None
    ok, jpeg = cv2.imencode(".jpg", np.zeros((4, 4, 3), np.uint8))
    assert ok and decode_jpeg(jpeg.tobytes()).shape == (4, 4, 3)


def test_grab_needs_a_block_under_the_magnet(world):
    assert "no block" in world.grab()
    assert world.release() == "not holding a block"


def test_misplacement_picks_an_in_bounds_neighbour(layout):
    import random

    corner = cell_to_world(layout, (0, 0))
    for seed in range(20):
        shift = Misplacement(1, layout, rng=random.Random(seed)).drift_m(1, corner)
        assert shift is not None
        cell = layout.cell_at(corner[0] + shift[0], corner[1] + shift[1])
        assert cell in {(1, 0), (0, 1)}
    assert Misplacement(2, layout).drift_m(1, corner) is None
    fixed = Misplacement(1, layout, offset=(2, 1)).drift_m(1, corner)
    assert fixed == pytest.approx((2 * layout.cell_m, layout.cell_m))


def test_vision_sees_every_block_on_the_whole_pad(world, layout):
    from llmdrone.actors.padview import occupied_cells

    camera = SimCamera.over(layout)
    finder = PadFinder(layout)
    empty = snapshot(world, camera)
    pose = finder.find(empty)
    assert pose is not None and occupied_cells(rectify(empty, pose, layout), layout) == []
    cells = [(0, 0), (2, 3), (5, 5), (5, 0)]
    for cell in cells:
        drop_block(world, layout, cell)
    image = snapshot(world, camera)
    pose = finder.find(image)
    assert pose is not None
    assert occupied_cells(rectify(image, pose, layout), layout) == sorted(cells)
