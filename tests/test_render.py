"""The projective renderer (sim/render.py) against pybullet's own renderer, and the camera's
pinhole model against pybullet's matrices and pixels."""

import cv2
import numpy as np
import pybullet as p
import pytest

from llmdrone.actors.vision.tags import TagDetector
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.camera import NEAR_M, SimCamera
from llmdrone.sim.render import Box, Renderer, RenderOptions, pybullet_boxes
from llmdrone.sim.world import BLOCK_COLOUR, World

pytestmark = pytest.mark.integration

RED = (round(BLOCK_COLOUR[0] * 255), round(BLOCK_COLOUR[1] * 255), round(BLOCK_COLOUR[2] * 255))
MIN_IOU = 0.95
"""Measured: 0.991 at 640x480 (0.994 at 1280x720); the same frame 1 px out scores 0.90 to 0.92."""


@pytest.fixture(scope="module")
def layout() -> PadLayout:
    return PadLayout()


def add_to_pybullet(world: World, box: Box) -> int:
    rgba = [c / 255 for c in box.rgb] + [1.0]
    half = [s / 2 for s in box.size_m]
    shape = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=world.client)
    return p.createMultiBody(0, -1, shape, box.centre_m, box.orientation_xyzw, physicsClientId=world.client)


def placed_blocks(layout: PadLayout) -> list[Box]:
    """Blocks on four cells: square, turned about z, tilted onto an edge, and tumbling in the air."""
    b = layout.block_m
    n = layout.cells

    def at(cell: tuple[int, int], z_m: float, euler: tuple[float, float, float]) -> Box:
        x, y = layout.cell_centre_m(cell)
        return Box((x, y, z_m), p.getQuaternionFromEuler(euler), (b, b, b), RED)

    tilt = 0.4
    return [
        at((1, n // 2), b / 2, (0, 0, 0)),
        at((n - 3, 1), b / 2, (0, 0, 0.6)),
        at((n // 2, n - 3), b / 2 * (np.cos(tilt) + np.sin(tilt)), (tilt, 0, 0)),
        at((n - 2, n - 2), 3 * b, (0.4, 0.7, 1.1)),
    ]


@pytest.fixture(scope="module")
def scene(layout):
    """A World with four more blocks, and all its boxes (its own blocks and drone too) as Boxes."""
    world = World(layout)
    for box in placed_blocks(layout):
        add_to_pybullet(world, box)
    yield world, pybullet_boxes(world.client)
    world.close()


def of_colour(rgb: np.ndarray, channel: int) -> np.ndarray:
    """Pixels strong in one channel (0 red, 1 green, 2 blue) and weak in the others."""
    others = np.delete(rgb, channel, axis=2)
    return (rgb[:, :, channel] > 100) & (others < 70).all(axis=2)


def red(rgb: np.ndarray) -> np.ndarray:
    return of_colour(rgb, 0)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_blocks_cover_the_pixels_pybullet_draws(scene, layout):
    world, boxes = scene
    camera = SimCamera.over(layout, 640, 480)
    theirs = red(world.render(640, 480, camera.view(), camera.projection()))
    ours = red(Renderer(layout, camera).render(boxes))
    assert theirs.sum() > 1000, "too few block pixels to compare"
    assert iou(ours, theirs) >= MIN_IOU
    # The threshold catches a renderer that is 2 px out, or 5, in either direction.
    for shift in ((2, 0), (0, 2), (-2, 0), (0, -2), (5, 0), (0, 5), (-5, 0), (0, -5)):
        assert iou(np.roll(ours, shift, axis=(0, 1)), theirs) < MIN_IOU


def tag_centres(rgb: np.ndarray) -> dict[int, np.ndarray]:
    # The process's shared detector: freeing a pupil_apriltags detector can corrupt the heap, and
    # a later test then dies in native code (CI saw pybullet's renderer abort).
    found = TagDetector().detect(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    return {tag_id: tag.centre_px for tag_id, tag in found.items()}


@pytest.mark.parametrize(("width", "height"), [(1280, 720), (640, 480)])
def test_tags_are_found_where_the_camera_projects_them(scene, layout, width, height):
    _, boxes = scene
    camera = SimCamera.over(layout, width, height)
    found = tag_centres(Renderer(layout, camera).render(boxes))
    assert sorted(found) == [0, 1, 2, 3, layout.origin_tag_id], "the pad's tags and the world's origin tag"
    centres = {**layout.tag_centres_m(), layout.origin_tag_id: layout.origin_tag_centre_m()[:2]}
    for tag_id, (x, y) in centres.items():
        expected = camera.project([(x, y, 0.0)])[0]
        assert np.linalg.norm(found[tag_id] - expected) < 2.0, f"tag {tag_id}"


def test_noise_and_blur_keep_the_tags_and_follow_the_seed(scene, layout):
    _, boxes = scene
    camera = SimCamera.over(layout, 640, 480)
    options = RenderOptions(noise_sigma=4.0, blur_sigma_px=0.8, seed=7)
    first, again = Renderer(layout, camera, options), Renderer(layout, camera, options)
    frames = [first.render(boxes) for _ in range(2)]
    assert sorted(tag_centres(frames[0])) == [0, 1, 2, 3, layout.origin_tag_id]
    assert not np.array_equal(frames[0], frames[1]), "noise must change from frame to frame"
    assert np.array_equal(again.render(boxes), frames[0])
    sharp = Renderer(layout, camera).render(boxes)
    assert 1.0 < np.abs(frames[0].astype(int) - sharp).mean() < 10.0


def test_motion_blur_smears_along_its_direction(scene, layout):
    _, boxes = scene
    camera = SimCamera.over(layout, 640, 480)

    def across_over_along(frame: np.ndarray) -> float:
        grey = frame.astype(float).mean(axis=2)
        return float(np.abs(np.diff(grey, axis=1)).sum() / np.abs(np.diff(grey, axis=0)).sum())

    sharp = Renderer(layout, camera).render(boxes)
    streaked = Renderer(layout, camera, RenderOptions(motion_blur_px=7, motion_blur_deg=0)).render(boxes)
    assert across_over_along(streaked) < 0.6 * across_over_along(sharp)


def test_project_agrees_with_pybullets_matrices(layout):
    camera = SimCamera.over(layout, 640, 480)
    view = np.asarray(camera.view()).reshape(4, 4).T
    projection = np.asarray(camera.projection()).reshape(4, 4).T
    lo, hi = -2 * layout.margin_m, layout.size_m + 2 * layout.margin_m
    points = np.random.default_rng(0).uniform((lo, lo, 0.0), (hi, hi, camera.eye_m[2] / 2), (200, 3))
    clip = np.c_[points, np.ones(len(points))] @ (projection @ view).T
    ndc = clip[:, :2] / clip[:, 3:]
    # ER_TINY_RENDERER samples column i at x = i of the viewport and stores rows bottom-up.
    expected = np.c_[(ndc[:, 0] + 1) * 640 / 2, (1 - ndc[:, 1]) * 480 / 2 - 1]
    assert np.abs(camera.project(points) - expected).max() < 0.5
    k = camera.intrinsics()
    info = camera.info(0, "sim")
    assert (info.fx_px, info.fy_px, info.cx_px, info.cy_px) == (k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    assert np.isnan(camera.project([camera.eye_m[0], camera.eye_m[1], camera.eye_m[2] + 1])).all()


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.75])
def test_pybullet_fills_the_pixels_whose_centres_project_inside(fraction):
    """A sheet whose corner projects to (u, v) fills columns from ceil(u) and rows from ceil(v)."""
    w, h = 64, 48
    camera = SimCamera(w, h, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    focal = camera.intrinsics()[0, 0]
    client = p.connect(p.DIRECT)
    try:
        top = 0.001
        edge = (6 + fraction) / focal * (1 - top)  # metres right of and below the image centre
        shape = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[0.2, 0.2, top / 2], rgbaColor=[1, 0, 0, 1], physicsClientId=client
        )
        p.createMultiBody(0, -1, shape, [edge + 0.2, -edge - 0.2, top / 2], physicsClientId=client)
        _, _, rgba, _, _ = p.getCameraImage(
            w, h, camera.view(), camera.projection(), renderer=p.ER_TINY_RENDERER, physicsClientId=client
        )
    finally:
        p.disconnect(client)
    sheet = red(np.reshape(np.asarray(rgba, np.uint8), (h, w, 4))[:, :, :3])
    u, v = camera.project([(edge, -edge, top)])[0]
    assert np.flatnonzero(sheet.any(axis=0))[0] == np.ceil(u)
    assert np.flatnonzero(sheet.any(axis=1))[0] == np.ceil(v)


def ground_under(camera: SimCamera, pixel: tuple[float, float]) -> np.ndarray:
    """The point of the ground that a pixel sees."""
    rotation, _ = camera.extrinsics()
    ray = rotation.T @ np.linalg.inv(camera.intrinsics()) @ (*pixel, 1.0)
    eye = np.asarray(camera.eye_m)
    return eye - ray * eye[2] / ray[2]


def test_boxes_behind_across_and_outside_the_view_are_drawn_safely(layout):
    camera = SimCamera.over(layout, 320, 240)
    renderer = Renderer(layout, camera)
    rotation, _ = camera.extrinsics()
    forward, down = rotation[2], rotation[1]
    eye = np.asarray(camera.eye_m)
    turned = p.getQuaternionFromEuler((0.3, 0.2, 0.1))
    behind = Box(tuple(eye - 0.3 * forward), turned, (0.05, 0.05, 0.05), (0, 255, 0))
    far_off = Box((50.0, 50.0, 0.0), turned, (0.1, 0.1, 0.1), (0, 255, 0))
    assert np.array_equal(renderer.render([behind, far_off]), renderer.render([]))
    # A slab under the lens, from behind the camera to 30 cm in front of it, through the near plane:
    # its top face shows down to where the near plane cuts it.
    below = eye + 0.03 * down
    across = Box.between(tuple(below - 0.1 * forward), tuple(below + 0.3 * forward), 0.02, (0, 0, 255))
    rows = np.flatnonzero(of_colour(renderer.render([across]), 2).any(axis=1))
    _, cut_row = camera.project([eye + 0.02 * down + NEAR_M * forward])[0]
    assert rows.max() == pytest.approx(cut_row, abs=1.0)
    left = ground_under(camera, (0.0, 120.0))
    straddling = Box((left[0], left[1], 0.05), turned, (0.1, 0.1, 0.1), (0, 0, 255))
    blue = of_colour(renderer.render([straddling]), 2)
    assert blue[:, 0].any() and blue[:, 1:].sum() > blue[:, 0].sum()
    jpeg = np.frombuffer(renderer.render_jpeg([across, straddling], quality=80), np.uint8)
    assert cv2.imdecode(jpeg, cv2.IMREAD_COLOR).shape == (240, 320, 3)


def test_a_tether_runs_between_its_ends(layout):
    camera = SimCamera.over(layout, 640, 480)
    s = layout.size_m
    start, end = (0.3 * s, 0.6 * s, 0.15), (0.7 * s, 0.4 * s, 0.01)
    frame = Renderer(layout, camera).render([Box.between(start, end, 0.003, (0, 255, 0))])
    for t in (0.1, 0.5, 0.9):
        point = np.add(start, np.subtract(end, start) * t)
        u, v = np.rint(camera.project([point])[0]).astype(int)
        assert of_colour(frame, 1)[v, u], f"at {t:.0%} of its length"


def test_a_moved_pad_is_drawn_where_pybullet_draws_it(layout):
    """The sim's --pad-pose: both renderers put the pad's tags where its pose takes them, the origin
    tag stays put, and the truth's cells follow the pad."""
    from llmdrone.schemas.pad import PadPlacement

    pose = PadPlacement(0.03, -0.01, 20.0)
    world = World(layout, pad_pose=pose)
    try:
        camera = SimCamera.over(layout, 1280, 720)
        ours = tag_centres(Renderer(layout, camera, pad_pose=pose).render([]))
        theirs = tag_centres(world.render(1280, 720, camera.view(), camera.projection()))
        centres = {i: pose.to_world(x, y) for i, (x, y) in layout.tag_centres_m().items()}
        centres[layout.origin_tag_id] = layout.origin_tag_centre_m()[:2]
        for frame in (ours, theirs):
            for tag_id, (x, y) in centres.items():
                if tag_id == 3:
                    continue  # behind the supply's blocks in pybullet's frame, at this turn
                expected = camera.project([(x, y, 0.0)])[0]
                assert np.linalg.norm(frame[tag_id] - expected) < 2.0, f"tag {tag_id}"
        x, y = pose.to_world(*layout.cell_centre_m((2, 7)))
        assert layout.cell_at(*pose.to_pad(x, y)) == (2, 7)
        assert pose.to_pad(*pose.to_world(0.01, 0.02)) == pytest.approx((0.01, 0.02))
    finally:
        world.close()
