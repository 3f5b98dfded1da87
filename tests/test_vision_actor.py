"""The vision actor on the sim's real renders, through JPEG, on the in-memory bus: drop-offs with
their cell and level, the pad's whole state, pickups, and every kind of bad input."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
import pybullet as p
import pytest

from llmdrone.actors.vision.actor import Vision
from llmdrone.actors.vision.detector import MODEL_PATH, BlockDetector, ColourDetector, OnnxDetector
from llmdrone.actors.vision.sync import PadSync
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import BLOCK_RGB, scene_boxes
from llmdrone.sim.render import Box, Renderer
from llmdrone.sim.scenes import set_down
from llmdrone.sim.world import World
from tests.fakes import FakeBus, FakeNetwork
from tests.test_sim_and_vision import LEANING_PAIR

pytestmark = pytest.mark.integration

LAYOUT = PadLayout(cells=10, surface="flat")
"""A flat pad: these tests pose blocks where the paper's humps and magnets would not let them
rest (across two blocks, over a border, just off the grid), to see vision judge each pose."""
CAMERA = SimCamera.over(LAYOUT, 1280, 720)


class Scene:
    """A sim world, its camera, and a vision actor fed its frames."""

    def __init__(self, detector: BlockDetector, layout: PadLayout = LAYOUT) -> None:
        camera = SimCamera.over(layout, 1280, 720)
        self.world = World(layout)
        self.renderer = Renderer(layout, camera)
        self.network = FakeNetwork()
        args = argparse.Namespace(sync="apriltag")
        bus = FakeBus("vision", self.network)
        self.vision = Vision(bus, layout, PadSync(layout, args, bus.log), detector)
        self.vision.start()
        self.seq = 0
        self.last_frame_ns = 0
        self.vision.on_camera_info(camera.info(time.time_ns(), "sim"))

    def frame(
        self, data: bytes | None = None, size: tuple[int, int] = (1280, 720), extra: Sequence[Box] = ()
    ) -> int:
        self.seq += 1
        jpeg = data if data is not None else self.renderer.render_jpeg([*scene_boxes(self.world), *extra])
        stamp = self.last_frame_ns = time.time_ns()
        self.vision.on_frame(
            m.Frame(
                stamp_ns=stamp,
                camera="sim",
                seq=self.seq,
                format="jpeg",
                width_px=size[0],
                height_px=size[1],
                data=memoryview(jpeg),
            )
        )
        return stamp

    def event(
        self,
        phase: Literal["picked", "released", "clear"],
        action: int,
        at: m.Vec3 = (0.0, 0.0, 0.1),
        extra: Sequence[Box] = (),
    ) -> None:
        stamp = time.time_ns()
        self.frame(extra=extra)
        event = m.DroneEvent(build_id="b", action_id=action, stamp_ns=stamp - 1, phase=phase, position_m=at)
        self.vision.on_drone_event(event)

    def drop(self, action: int, x_m: float, y_m: float) -> m.Observation:
        self.event("picked", action)
        truth = set_down(self.world, x_m, y_m)
        self.event("clear", action)
        seen = self.network.of(keys.VISION_OBSERVATION)[-1]
        assert seen.action_id == action
        # Off the grid, the sim has no cell for the block, and vision must report none either.
        assert seen.cell == truth.cell, f"vision saw {seen}, the sim left {truth}"
        return seen

    def whole_pad(self) -> m.SceneState:
        """Vision's whole-pad view from the last frame, however long ago that came: the scene
        query waits for a frame taken after its stamp, and these tests send frames only by hand."""
        return self.vision.scene(m.SceneRequest(stamp_ns=self.last_frame_ns - 1))

    def logs(self, level: str) -> list[str]:
        return [text for _, lvl, text in self.network.logs if lvl == level]


@pytest.fixture(params=["yolo", "classical"])
def scene(request):
    s = Scene(OnnxDetector(MODEL_PATH) if request.param == "yolo" else ColourDetector())
    s.frame()
    s.vision.sync_once()
    assert s.network.of(keys.VISION_PAD), s.logs("warning")
    yield s
    s.world.close()


def test_a_drop_off_gives_its_cell_and_a_block_set_on_another_its_level(scene):
    first = scene.drop(0, *LAYOUT.cell_centre_m((3, 4)))
    assert (first.cell, first.level) == ((3, 4), 0)
    assert first.block_px > 0 and not first.disturbed, "a block alone changes about its own image"
    assert first.blocks_after == first.blocks_before + 1, "the detector counted the new block"
    second = scene.drop(1, *LAYOUT.cell_centre_m((3, 4)))
    assert (second.cell, second.level) == ((3, 4), 1), second
    state = scene.whole_pad()
    assert [(c.cell, c.height) for c in state.occupancy] == [((3, 4), 2)]
    drawn = {o.kind: o for o in scene.network.of(keys.VISION_OVERLAY)}
    assert len(drawn["pad"].outlines) == 5, "the grid's edge and its four tags"
    assert any(o.label == "cell (3, 4), level 1" for o in drawn["drop-off"].outlines)


def test_a_drop_off_that_leaves_two_blocks_leaning_on_each_other_is_reported_disturbed(scene):
    """A windy L in bench/builds.py was reported done with its last block and a neighbour tipped
    against each other: from above that pair looks like two seated blocks, but the drop-off
    changed 1.47 times a block's image."""
    b = LAYOUT.block_m
    seated = Box((*LAYOUT.cell_centre_m((4, 2)), b / 2), (0.0, 0.0, 0.0, 1.0), (b, b, b), BLOCK_RGB)
    leaning = [Box(centre, xyzw, (b, b, b), BLOCK_RGB) for centre, xyzw in LEANING_PAIR]
    scene.event("picked", 0, extra=[seated])
    scene.event("clear", 0, extra=leaning)
    seen = scene.network.of(keys.VISION_OBSERVATION)[-1]
    assert seen.cell in {(3, 2), (4, 2)} and seen.disturbed, seen
    assert any("times its block's image" in text for text in scene.logs("warning"))


def test_a_block_off_its_cells_centre_is_found_in_the_cell_it_rests_in(scene):
    x, y = LAYOUT.cell_centre_m((6, 2))
    seen = scene.drop(0, x + 0.007, y - 0.004)
    (truth,) = [t for t in scene.world.truth() if t.cell is not None]
    off_x, off_y = truth.position_m[0] - x, truth.position_m[1] - y
    assert truth.cell == (6, 2) and off_x > 0.005 and off_y < -0.002, f"the sim leaves it off centre: {truth}"
    assert (seen.cell, seen.level) == ((6, 2), 0), seen


def test_a_block_resting_on_a_neighbours_overhang_is_one_level_up_over_its_own_cell(scene):
    """A block that lands half on the block in front of it, off that block's cell, looks from the
    camera much like one a few millimetres further out on the pad. Only the block one level up
    clears the block in front as vision measured it, so that is what vision reports."""
    x, y = LAYOUT.cell_centre_m((4, 6))
    front = scene.drop(0, x, y + 0.006)
    assert (front.cell, front.level) == ((4, 6), 0)
    x, y = LAYOUT.cell_centre_m((4, 7))
    behind = scene.drop(1, x, y - 0.006)
    truth = [(t.cell, t.level) for t in scene.world.truth() if t.cell == (4, 7)]
    assert truth == [((4, 7), 1)], "the sim should leave the block on the one in front"
    assert (behind.cell, behind.level) == ((4, 7), 1), behind


def test_a_block_across_the_gap_between_two_blocks_is_one_level_up(scene):
    """Two blocks set a little towards the cell between them leave too narrow a gap: a block
    dropped there rests across both, one level up over an empty cell."""
    x, y = LAYOUT.cell_centre_m((4, 6))
    scene.drop(0, x, y + 0.005)
    x, y = LAYOUT.cell_centre_m((4, 8))
    scene.drop(1, x, y - 0.005)
    x, y = LAYOUT.cell_centre_m((4, 7))
    across = scene.drop(2, x, y)
    truth = [(t.cell, t.level) for t in scene.world.truth() if t.cell == (4, 7)]
    assert truth == [((4, 7), 1)], "the sim should leave the block across the two"
    assert (across.cell, across.level) == ((4, 7), 1), across


def test_a_block_across_two_blocks_off_centre_is_in_the_cell_its_centre_is_over(scene):
    """A block that comes to rest across two blocks 1 mm apart, its centre 3.7 mm inside the cell
    of one of them: where its top lies over either block's top, the image does not change. Vision
    took only one of them as its support and put the block over the other's cell (bench/vision.py,
    seed 3, had it so)."""
    scene.drop(0, 0.0491, 0.0074)
    scene.drop(1, 0.0318, 0.0134)
    across = scene.drop(2, 0.0418, 0.0096)
    truth = [(t.cell, t.level) for t in scene.world.truth() if t.level == 1]
    assert truth == [((2, 0), 1)], "the sim should leave the block across the two"
    assert (across.cell, across.level) == ((2, 0), 1), across


def test_the_whole_pad_is_seen_at_the_height_of_the_blocks_tops():
    """A block's top, seen through the pad plane's homography, lies beyond its cell, away from
    the camera: on a small pad, with the camera close, far enough to land in the next cell (the
    windy preset's build on a 4x4 pad counted a block that was not there)."""
    small = PadLayout(cells=4, surface="flat")
    scene = Scene(ColourDetector(), small)
    scene.frame()
    scene.vision.sync_once()
    eye = np.asarray(SimCamera.over(small).eye_m[:2])
    for cell in [(0, 3), (3, 3), (0, 0), (3, 0)]:
        centre = np.asarray(small.cell_centre_m(cell))
        away = (centre - eye) / np.linalg.norm(centre - eye)
        set_down(scene.world, *(centre + 0.006 * away))
    x, y = small.cell_centre_m((1, 1))
    set_down(scene.world, x + 0.008, y)  # the windy build's block: 1.5 mm from its cell's border
    scene.frame()
    state = scene.whole_pad()
    truth = scene.world.block_cells()
    scene.world.close()
    assert state.cells == truth


def test_a_block_just_past_a_border_is_seen_in_its_own_cell_not_the_one_its_sides_lean_into():
    """Seen from the side, a block shows the faces that look towards the camera, and at the height
    of its top those lie on the camera's side of it: a block 1.4 mm past the border of the cell
    towards the camera, as the lab preset's build left one, was counted in that cell too."""
    small = PadLayout(cells=4, surface="flat")
    scene = Scene(ColourDetector(), small)
    scene.frame()
    scene.vision.sync_once()
    eye_x = SimCamera.over(small).eye_m[0]
    for cell in [(1, 1), (3, 1), (1, 3), (3, 3)]:
        x, y = small.cell_centre_m(cell)
        border = x - small.cell_m / 2 if x > eye_x else x + small.cell_m / 2
        set_down(scene.world, border + np.sign(x - eye_x) * 0.0014, y)
    scene.frame()
    state = scene.whole_pad()
    truth = scene.world.block_cells()
    scene.world.close()
    assert truth == [(1, 1), (1, 3), (3, 1), (3, 3)]
    assert state.cells == truth


def test_a_block_just_off_the_grid_is_off_it_and_not_stacked_on_its_neighbour():
    """A block whose centre lands 2 mm past the grid's edge rests on the pad's margin, off the
    grid. Seen only up to the grid's edge, its change was a third of a block, which reads as one
    resting on the block beside it: the windy build counted it stacked in (2, 0)."""
    small = PadLayout(cells=4, surface="flat")
    scene = Scene(ColourDetector(), small)
    scene.frame()
    scene.vision.sync_once()
    scene.drop(0, 0.0355, 0.0155)
    x, _ = small.cell_centre_m((2, 0))
    off = scene.drop(1, x + 0.001, -0.0022)
    state = scene.whole_pad()
    truth = scene.world.block_cells()
    scene.world.close()
    assert truth == [(1, 0)]
    assert off.cell is None, off
    assert state.cells == truth


def test_the_whole_pad_is_read_from_the_last_frame_however_long_ago_it_came(scene):
    """A scene query is answered from a frame taken after its stamp. These tests asked for one
    taken in the last second, which a busy machine can take longer than to judge a drop-off: with
    no new frame, vision rightly said it had no pad."""
    scene.drop(0, *LAYOUT.cell_centre_m((3, 4)))
    time.sleep(1.2)  # a second's work on a busy machine
    stale = scene.vision.scene(m.SceneRequest(stamp_ns=time.time_ns() - 10**9))
    assert not stale.pad_found and stale.reason == "no frame with the pad's tags"
    assert scene.whole_pad().cells == [(3, 4)]


def test_an_event_handled_late_is_judged_on_the_first_frame_after_it(scene):
    """A vision actor that falls behind (a busy machine, a replay at 4x) handles a drone event
    after more frames have come. Judged on the newest, its "before" frame already showed the
    block down, and the drop-off saw no change."""
    picked_ns = time.time_ns()
    scene.frame()  # the pad as it was when the drone picked the block up
    set_down(scene.world, *LAYOUT.cell_centre_m((4, 6)))
    scene.frame()  # the block down, before vision has got to the pickup
    scene.vision.on_drone_event(
        m.DroneEvent(
            build_id="b", action_id=0, stamp_ns=picked_ns, phase="picked", position_m=(0.0, 0.0, 0.1)
        )
    )
    scene.event("clear", 0)
    seen = scene.network.of(keys.VISION_OBSERVATION)[-1]
    assert (seen.cell, seen.level) == ((4, 6), 0), seen


def test_an_empty_pad_has_no_blocks(scene):
    state = scene.whole_pad()
    assert state.pad_found and state.cells == [] and state.occupancy == []


def test_a_corrupt_jpeg_is_said_and_skipped(scene):
    scene.frame(b"\xff\xd8\xff\xe0 not really a jpeg")
    scene.vision.sync_once()
    assert any("not a valid image" in t for t in scene.logs("warning"))
    seen = scene.drop(0, *LAYOUT.cell_centre_m((1, 1)))
    assert seen.cell == (1, 1), "the next good frames work"


def test_a_frame_of_the_wrong_size_is_said_and_skipped(scene):
    before = scene.vision._latest
    scene.frame(size=(640, 480))
    assert scene.vision._latest is before
    assert any("640x480" in t and "skipped" in t for t in scene.logs("warning"))


def test_a_frame_with_no_tags_gives_a_clear_observation(scene):
    _, blank = cv2.imencode(".jpg", np.full((720, 1280, 3), 128, np.uint8))
    scene.event("picked", 0)
    scene.vision._pose = None  # a vision that never saw the pad
    clear = m.DroneEvent(
        build_id="b", action_id=0, stamp_ns=time.time_ns(), phase="clear", position_m=(0, 0, 0)
    )
    scene.frame(blank.tobytes())
    scene.vision.on_drone_event(clear)
    seen = scene.network.of(keys.VISION_OBSERVATION)[-1]
    assert not seen.pad_found and seen.cell is None and "tags" in seen.reason
    assert any("cannot see all four pad tags" in t for t in scene.logs("warning"))


def test_a_tag_hidden_by_the_drone_uses_the_pad_last_seen(scene):
    tags = LAYOUT.tag_centres_m()
    x, y = tags[2]
    drone_over_tag = Box((x, y, 0.05), (0.0, 0.0, 0.0, 1.0), (0.092, 0.092, 0.03), (38, 38, 46))
    scene.event("picked", 0)
    set_down(scene.world, *LAYOUT.cell_centre_m((5, 5)))
    clear = m.DroneEvent(
        build_id="b", action_id=0, stamp_ns=time.time_ns(), phase="clear", position_m=(0, 0, 0)
    )
    scene.frame(extra=[drone_over_tag])
    scene.vision.on_drone_event(clear)
    seen = scene.network.of(keys.VISION_OBSERVATION)[-1]
    assert any("cannot see all four pad tags" in t for t in scene.logs("warning"))
    assert seen.cell == (5, 5), seen


def test_a_camera_that_moved_mid_build_is_resynced_and_reports_no_false_placement(scene):
    for _ in range(3):
        scene.frame()
        scene.vision.sync_once()
    scene.event("picked", 0)
    x, y, z = CAMERA.eye_m
    scene.renderer = Renderer(LAYOUT, SimCamera(1280, 720, (x + 0.03, y + 0.02, z), CAMERA.target_m))
    scene.frame()
    scene.vision.sync_once()
    assert any("camera moved" in t for t in scene.logs("warning"))
    scene.event("clear", 0)
    seen = scene.network.of(keys.VISION_OBSERVATION)[-1]
    assert seen.cell is None and "camera moved" in seen.reason


def test_a_block_that_left_its_slot_is_a_pickup_and_one_that_stayed_is_not(scene):
    scene.event("clear", 0)  # the drone is away: the watch follows the supply
    assert scene.vision.pickups.armed and scene.vision.pickups.blocks, "it found the supply's blocks"
    supply = [o for o in scene.network.of(keys.VISION_OVERLAY) if o.kind == "supply"][-1]
    assert supply.outlines and supply.points_px, "the blocks' boxes and their features are drawn"
    slot_m = LAYOUT.supply_slot_m(0)
    scene.event("picked", 1, at=(slot_m[0], slot_m[1], 0.12))
    block = next(b for b in scene.world.blocks if b.slot == 0)
    p.resetBasePositionAndOrientation(
        block.body, [0.5, 0.5, 0.008], [0, 0, 0, 1], physicsClientId=scene.world.client
    )
    scene.event("released", 1)
    picked = scene.network.of(keys.VISION_PICKUP)[-1]
    assert picked.action_id == 1 and picked.picked is True, picked.reason
    scene.event("clear", 1)
    slot_m = LAYOUT.supply_slot_m(1)
    scene.event("picked", 2, at=(slot_m[0], slot_m[1], 0.12))
    scene.event("released", 2)
    missed = scene.network.of(keys.VISION_PICKUP)[-1]
    assert missed.action_id == 2 and missed.picked is False and "still in its slot" in missed.reason


def test_a_look_at_the_whole_pad_during_a_drop_off_does_not_make_the_block_its_own_base(scene):
    """Replay with a live vision saw it: a scene query answered from a frame with the new block
    already down put it in vision's belief, and the drop-off then took it for one stacked on itself."""
    scene.event("picked", 0)
    set_down(scene.world, *LAYOUT.cell_centre_m((2, 7)))
    scene.frame()
    assert scene.whole_pad().cells == [(2, 7)]
    scene.event("clear", 0)
    seen = scene.network.of(keys.VISION_OBSERVATION)[-1]
    assert (seen.cell, seen.level) == ((2, 7), 0)


def test_a_look_at_the_whole_pad_puts_no_phantom_block_into_visions_record(scene):
    """The issue's second wrong claim came from here: the whole-pad view read a block one level up
    on (4, 0) as a block in (5, 0), vision's record took every cell seen from above, and later
    drop-offs were judged against that phantom. Now a look from above changes nothing vision
    knows, a belief the frame disputes neither, and one it bears out, level by level, becomes
    the record (after a restart, say)."""
    scene.drop(0, *LAYOUT.cell_centre_m((4, 0)))
    scene.drop(1, *LAYOUT.cell_centre_m((4, 0)))
    record = dict(scene.vision.heights)
    assert record == {(4, 0): 2}
    scene.whole_pad()
    assert scene.vision.heights == record, "a look from above changes nothing vision knows"
    phantom = [m.CellState(cell=(4, 0), height=1), m.CellState(cell=(5, 0), height=1)]
    asked = scene.vision.scene(m.SceneRequest(stamp_ns=scene.last_frame_ns - 1, expect=phantom))
    assert [(d.cell, d.seen) for d in asked.doubts] and scene.vision.heights == record
    del scene.vision.heights[(4, 0)]  # as after a restart
    right = [m.CellState(cell=(4, 0), height=2)]
    agreed = scene.vision.scene(m.SceneRequest(stamp_ns=scene.last_frame_ns - 1, expect=right))
    assert agreed.doubts == [] and scene.vision.heights == {(4, 0): 2}


def test_what_the_view_from_above_cannot_tell_another_camera_settles_and_a_false_stack_stays_in_doubt():
    """A true stack of two among touching neighbours: from above, its top explains next to nothing
    that one block would not, so that view alone cannot confirm it, and a build holding exactly
    that pad failed; nor can it tell the stack from a belief of one block there, which it agreed
    with. The sim's oblique camera sees the stack's sides: it settles the true stack, doubts the
    belief one block short, and a believed stack that is one block stays in doubt."""
    layout = PadLayout(cells=8)
    s = Scene(ColourDetector(), layout)
    oblique = SimCamera.oblique(layout, 90, 65)
    oblique_render = Renderer(layout, oblique)
    rows = [(i, 4) for i in range(1, 7)] + [(i, 5) for i in range(2, 5)]
    belief = [m.CellState(cell=c, height=2 if c == (4, 4) else 1) for c in rows]
    short = [m.CellState(cell=c, height=1) for c in rows]

    def judged(with_oblique: bool, belief: list[m.CellState] = belief) -> m.SceneState:
        stamp = time.time_ns()
        s.frame()
        s.vision.sync_once()
        if with_oblique:
            jpeg = oblique_render.render_jpeg(scene_boxes(s.world))
            frame = m.Frame(
                stamp_ns=time.time_ns(),
                camera="oblique",
                seq=s.seq,
                format="jpeg",
                width_px=1280,
                height_px=720,
                data=memoryview(jpeg),
            )
            s.vision.on_frame(frame)
        return s.vision.scene(m.SceneRequest(stamp_ns=stamp, expect=belief))

    try:
        for cell in rows:
            set_down(s.world, *layout.cell_centre_m(cell))
        top = set_down(s.world, *layout.cell_centre_m((4, 4)))
        assert (top.cell, top.level) == ((4, 4), 1)
        alone = judged(with_oblique=False)
        assert [(d.cell, d.kind) for d in alone.doubts] == [((4, 4), "cannot_tell")]
        assert alone.views == ["sim"] and alone.settled == []
        assert judged(with_oblique=False, belief=short).doubts == [], "from above, one block looks the same"

        s.vision.on_camera_info(oblique.info(time.time_ns(), "oblique"))
        both = judged(with_oblique=True)
        assert both.doubts == [] and both.views == ["sim", "oblique"]
        assert [d.cell for d in both.settled] == [(4, 4)]
        assert "camera 'oblique' sees it as believed" in both.settled[0].why
        one_short = judged(with_oblique=True, belief=short)
        assert [(d.cell, d.seen, d.kind) for d in one_short.doubts] == [((4, 4), 2, "height")]
        assert one_short.doubts[0].why.startswith("camera 'oblique': a stack 2 high")

        stacked = next(b for b, t in zip(s.world.blocks, s.world.truth(), strict=True) if t.level == 1)
        p.resetBasePositionAndOrientation(
            stacked.body, [-1.0, -1.0, 0.01], [0, 0, 0, 1], physicsClientId=s.world.client
        )
        false = judged(with_oblique=True)
        assert [d.cell for d in false.doubts] == [(4, 4)] and false.settled == []
    finally:
        s.world.close()
