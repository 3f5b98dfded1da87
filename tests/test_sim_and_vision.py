"""Real pybullet renders read by the real vision pipeline."""

import math
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pytest

from bench.direct import DirectLink
from llmdrone.actors.drone.mission import Drone
from llmdrone.actors.drone.profile import PROFILES
from llmdrone.actors.drone.record import FlightRecord
from llmdrone.actors.vision.pad import PadFinder, decode_jpeg, rectify
from llmdrone.actors.vision.state import PadCamera, by_homography, changed_region, pad_roi
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout, PadPlacement
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import BLOCK_RGB, scene_boxes
from llmdrone.sim.presets import PRESETS
from llmdrone.sim.render import Box, Renderer
from llmdrone.sim.world import PHYSICS_HZ, Faults, World
from tests.fakes import FakeBus

pytestmark = pytest.mark.integration
CAMERA = SimCamera.over(PadLayout(cells=6), 640, 480)


@pytest.fixture(scope="module")
def layout() -> PadLayout:
    return PadLayout(cells=6)  # CAMERA's


@pytest.fixture
def world(layout):
    w = World(layout)
    yield w
    w.close()


@pytest.fixture
def pilot(world, layout, tmp_path):
    """The drone actor's own flight code, flying the sim's vehicle in this process."""
    link = DirectLink(world, world.drones[0])
    return Drone(FakeBus("drone"), link, layout, FlightRecord(tmp_path / "drone.sqlite"), PROFILES["paper"])


def fast_pilot(world: World, tmp_path: Path) -> Drone:
    """The drone actor's own flight code with the fast profile, flying this world's vehicle."""
    link = DirectLink(world, world.drones[0])
    return Drone(
        FakeBus("drone"), link, world.layout, FlightRecord(tmp_path / "drone.sqlite"), PROFILES["fast"]
    )


def drop_block(pilot: Drone, layout: PadLayout, cell, action: int = 0) -> None:
    x, y, z = PadPlacement().cell_point(layout, cell)
    result = pilot.place(m.DroneTarget(build_id="b", action_id=action, drop_m=(x, y, z)))
    assert result.ok, result.error


def snapshot(world: World, layout: PadLayout) -> np.ndarray:
    """A frame as the sim publishes it: its own renderer, through JPEG."""
    renderer = Renderer(layout, CAMERA)
    image = decode_jpeg(renderer.render_jpeg(scene_boxes(world)))
    assert image is not None
    return image


def test_cell_mapping(layout):
    assert layout.cell_at(0.001, 0.001) == (0, 0)
    assert layout.cell_at(layout.size_m - 0.001, 0.0) == (5, 0)
    assert layout.cell_at(-0.001, 0.0) is None
    assert layout.cell_at(*layout.cell_centre_m((4, 2))) == (4, 2)
    x, y = layout.cell_centre_m((1, 2))
    assert PadPlacement(1.0, 2.0, z_m=0.5).cell_point(layout, (1, 2)) == pytest.approx(
        (1.0 + x, 2.0 + y, 0.5)
    )


def test_vision_finds_the_pad_by_its_tags(world, layout):
    pose = PadFinder(layout).find(snapshot(world, layout))
    assert pose is not None and pose.tags_seen == [0, 1, 2, 3]


@pytest.mark.parametrize("cell", [(0, 0), (5, 5), (2, 3), (5, 0)])
def test_vision_sees_the_cell_a_block_landed_in(world, layout, pilot, cell):
    finder = PadFinder(layout)
    before = snapshot(world, layout)
    drop_block(pilot, layout, cell)
    after = snapshot(world, layout)
    assert world.block_cells() == [cell]
    pose = finder.find(after)
    assert pose is not None
    rotation, translation = CAMERA.extrinsics()
    camera = PadCamera(CAMERA.intrinsics(), np.zeros(0), rotation, translation)
    region = changed_region(before, after, pad_roi(camera, layout, after.shape))
    assert region is not None
    seen = layout.cell_at(*by_homography(pose.image_to_pad, region.centroid_px))
    assert seen == cell, f"vision saw {seen} ({region.area_px} px) for a block in {cell}"


def test_no_change_means_no_cell(world, layout):
    image = snapshot(world, layout)
    pose = PadFinder(layout).find(image)
    assert pose is not None
    assert changed_region(image, image.copy()) is None


def test_corrupt_frames_are_not_images():
    assert decode_jpeg(b"not a jpeg") is None
    assert decode_jpeg(b"") is None
    ok, jpeg = cv2.imencode(".jpg", np.zeros((4, 4, 3), np.uint8))
    assert ok and decode_jpeg(jpeg.tobytes()).shape == (4, 4, 3)


def test_vision_sees_every_block_on_the_whole_pad(world, layout, pilot):
    from llmdrone.actors.vision.pad import occupied_cells

    finder = PadFinder(layout)
    empty = snapshot(world, layout)
    pose = finder.find(empty)
    assert pose is not None and occupied_cells(rectify(empty, pose, layout), layout) == []
    cells = [(0, 0), (2, 3), (5, 5), (5, 0)]
    for action, cell in enumerate(cells):
        drop_block(pilot, layout, cell, action)
    image = snapshot(world, layout)
    pose = finder.find(image)
    assert pose is not None
    assert occupied_cells(rectify(image, pose, layout), layout) == sorted(cells)


def test_blocks_rest_on_the_pad_where_vision_models_them(world, layout, pilot):
    """Vision's model of a block (actors/vision/state.Block) puts its base on the pad's plane.
    A sim whose blocks sink a millimetre below it shifts every fit towards the camera."""
    from llmdrone.actors.vision.state import Block

    drop_block(pilot, layout, (2, 2))
    drop_block(pilot, layout, (2, 2), action=1)
    truth = {t.level: t.position_m for t in world.truth() if t.cell == (2, 2)}
    assert sorted(truth) == [0, 1]
    for level, (x, y, z) in truth.items():
        assert abs(z - Block(x, y, level).centre(layout)[2]) < 3e-4, f"level {level} rests at z = {z:.4f} m"
    tray = [world.position(b)[2] for b in world.blocks if b.slot is not None]
    assert tray and all(abs(z - layout.block_m / 2) < 3e-4 for z in tray)


@pytest.mark.parametrize("size_px", [(640, 480), (1280, 720)])
def test_a_stacked_block_is_not_taken_for_a_block_in_the_next_cell(layout, size_px):
    """The wrong claims of the issue: a block one level up on (4, 0) read as a block in (5, 0),
    and a build that believed so reported done. The whole-pad check sees each belief that is
    not the pad, and none that is."""
    from llmdrone.actors.vision.verify import verify
    from llmdrone.sim.scenes import set_down

    world = World(layout)
    try:
        for cell in [(3, 0), (4, 0), (4, 0), (1, 3)]:
            set_down(world, *layout.cell_centre_m(cell))
        truth = sorted((t.cell, t.level) for t in world.truth() if t.cell)
        assert truth == [((1, 3), 0), ((3, 0), 0), ((4, 0), 0), ((4, 0), 1)]
        over = SimCamera.over(layout, *size_px)
        rotation, translation = over.extrinsics()
        camera = PadCamera(over.intrinsics(), np.zeros(0), rotation, translation)
        image = decode_jpeg(Renderer(layout, over).render_jpeg(scene_boxes(world)))
        assert image is not None
        pad = {(3, 0): 1, (4, 0): 2, (1, 3): 1}
        assert verify(image, camera, layout, pad) == []
        wrong = {
            "stack read as the next cell": ({(3, 0): 1, (4, 0): 1, (5, 0): 1, (1, 3): 1}, {(5, 0)}),
            "stack top missed": ({(3, 0): 1, (4, 0): 1, (1, 3): 1}, {(4, 0)}),
            "one level too many": ({(3, 0): 1, (4, 0): 3, (1, 3): 1}, {(4, 0)}),
            "stacked on the wrong neighbour": ({(3, 0): 2, (4, 0): 1, (1, 3): 1}, {(3, 0), (4, 0)}),
            "a block gone": ({(3, 0): 1, (4, 0): 2}, {(1, 3)}),
            "a block never placed": ({**pad, (5, 5): 1}, {(5, 5)}),
        }
        for name, (belief, cells) in wrong.items():
            doubted = {d.cell for d in verify(image, camera, layout, belief)}
            assert doubted and doubted <= cells, f"{name}: {doubted}"
    finally:
        world.close()


@pytest.mark.parametrize("size_px", [(640, 480), (1280, 720)])
@pytest.mark.parametrize(
    ("cells", "pad", "believed", "doubted"),
    [
        pytest.param(
            7,
            {(3, 0): (0.0, 0.0), (3, 1): (0.0, 0.0), (3, 2): (0.0, 0.0), (2, 1): (0.0, 0.0)},
            {(3, 0): 1, (3, 1): 2, (3, 2): 1, (2, 1): 1},
            {(3, 1)},
            id="a stack's top over the block behind it",
        ),
        pytest.param(
            6,
            {(0, 0): (0.0, 0.0), (2, 0): (-0.006, 0.0), (3, 0): (0.0, 0.0)},
            {(0, 0): 1, (1, 0): 1, (2, 0): 1, (3, 0): 1},
            {(1, 0)},
            id="one block near a border taken for two",
        ),
    ],
)
def test_the_whole_pad_check_does_not_confirm_what_one_view_cannot_settle(
    cells, pad, believed, doubted, size_px
):
    """Two builds of touching blocks in bench/builds.py reported done on a pad the sim did not
    hold: a block that landed in front of (3, 1) was taken for a second one on it, and a block
    knocked towards (1, 0) stood for a block there as well. From one camera each belief
    fits the image about as well as the truth, so the check must not call it agreed."""
    from llmdrone.actors.vision.verify import verify
    from llmdrone.sim.scenes import set_down

    layout = PadLayout(cells=cells)
    world = World(layout)
    try:
        for cell, (dx, dy) in pad.items():
            x, y = layout.cell_centre_m(cell)
            set_down(world, x + dx, y + dy)
        over = SimCamera.over(layout, *size_px)
        rotation, translation = over.extrinsics()
        camera = PadCamera(over.intrinsics(), np.zeros(0), rotation, translation)
        image = decode_jpeg(Renderer(layout, over).render_jpeg(scene_boxes(world)))
        assert image is not None
        truth: dict = {}
        for t in world.truth():
            if t.cell is not None:
                truth[t.cell] = truth.get(t.cell, 0) + 1
        assert truth != believed
        assert verify(image, camera, layout, truth) == [], "the truth itself is agreed"
        assert {d.cell for d in verify(image, camera, layout, believed)} == doubted
    finally:
        world.close()


HOLLOW_SQUARE = [(i, j) for i in (2, 3, 4) for j in (1, 2, 3) if (i, j) != (3, 2)]
LEANING_PAIR = [
    ((0.0766, 0.0473, 0.0098), (-0.0046, -0.4684, -0.0087, 0.8835)),
    ((0.0636, 0.0476, 0.0191), (-0.0023, -0.4682, -0.0132, 0.8835)),
]
"""A windy build in bench/builds.py reported this hollow square done: the block of (4, 2) and
one more stood tipped against each other over the hollow (3, 2), as the sim's truth put them."""


@pytest.mark.parametrize("leaning", [True, False], ids=["two blocks leaning into the hollow", "flat control"])
def test_the_whole_pad_check_sees_a_block_in_a_cell_believed_empty_between_neighbours(leaning):
    """Between two believed neighbours that stand off towards it, a block in a cell believed
    empty adds little area beyond theirs: the check must still see it there."""
    from llmdrone.actors.vision.verify import verify

    layout = PadLayout(cells=8)
    b = layout.block_m
    flat = (0.0, 0.0, 0.0, 1.0)
    poses = [((*layout.cell_centre_m(c), b / 2), flat) for c in HOLLOW_SQUARE if c != (4, 2)]
    poses += LEANING_PAIR if leaning else [((*layout.cell_centre_m((4, 2)), b / 2), flat)]
    boxes = [Box(centre, xyzw, (b, b, b), BLOCK_RGB) for centre, xyzw in poses]
    over = SimCamera.over(layout)
    rotation, translation = over.extrinsics()
    camera = PadCamera(over.intrinsics(), np.zeros(0), rotation, translation)
    image = decode_jpeg(Renderer(layout, over).render_jpeg(boxes))
    assert image is not None
    doubts = verify(image, camera, layout, dict.fromkeys(HOLLOW_SQUARE, 1))
    assert [d.cell for d in doubts] == ([(3, 2)] if leaning else []), doubts


@pytest.mark.parametrize("layout", [PadLayout(cells=6, surface="flat")], ids=["flat pad"])
def test_a_block_that_meets_something_over_its_cell_goes_to_the_tray_and_says_why(world, layout, pilot):
    """A block left leaning over the edge of (2, 2) keeps the drone's block off the pad: the
    drone leaves its block in the tray and answers "in_the_way", for the planner to go around.
    (On the paper's pad the humps and magnets seat such a block in a cell, out of the way.)"""
    from llmdrone.sim.scenes import set_down

    x, y = layout.cell_centre_m((2, 2))
    set_down(world, x + 0.7 * layout.block_m, y)
    pilot.record.use_slot()  # set_down took the first slot's block
    cx, cy, cz = PadPlacement().cell_point(layout, (2, 2))
    result = pilot.place(m.DroneTarget(build_id="b", action_id=0, drop_m=(cx, cy, cz)))
    assert not result.ok and result.failure == "in_the_way", result.error
    assert "left it in the tray" in result.error
    tx, ty, _ = layout.tray_m
    in_tray = [t for t in world.truth() if np.hypot(t.position_m[0] - tx, t.position_m[1] - ty) < 0.03]
    assert len(in_tray) == 1 and not in_tray[0].held and world.drones[0].held is None


@pytest.mark.parametrize(("surface", "settles_within_m"), [("humps", 0.001), ("flat", None)])
def test_on_the_papers_pad_a_block_set_a_few_millimetres_off_slides_into_its_cell(surface, settles_within_m):
    """The pad's humps and magnets take up a landing error of a few millimetres, as the paper's
    design means them to; a flat pad leaves the block where it fell. On a block, the block's own
    hump does the same one level up."""
    from llmdrone.sim.scenes import set_down

    layout = PadLayout(cells=6, surface=surface)
    world = World(layout)
    try:
        x, y = layout.cell_centre_m((2, 2))
        low = set_down(world, x + 0.003, y - 0.002, yaw_deg=8)
        high = set_down(world, x - 0.0025, y + 0.002)
        assert (low.cell, low.level, high.cell, high.level) == ((2, 2), 0, (2, 2), 1)
        for truth, z in ((low, 0.5), (high, 1.5)):
            off = float(np.hypot(truth.position_m[0] - x, truth.position_m[1] - y))
            if settles_within_m is None:
                assert off > 0.002, "a flat pad does not move a block"
            else:
                assert off < settles_within_m, f"level {truth.level} rests {1000 * off:.1f} mm off"
                assert abs(truth.position_m[2] - z * layout.block_m) < 3e-4
    finally:
        world.close()


@pytest.mark.parametrize("pad_yaw_deg", [20.0, 70.0])
def test_on_a_turned_pad_the_drone_turns_its_block_square_to_the_cell_and_it_seats(tmp_path, pad_yaw_deg):
    """The supply is square to the world and the pad is not: a block brought 20 degrees askew
    stands on its cell's hump, out of the pad magnet's reach (one CI run: two cells "blocked" on
    a pad turned 20 degrees). The drone turns it the least way (70 degrees: -20) and it seats."""
    layout = PadLayout(cells=6)
    world = World(layout, pad_pose=PadPlacement(0.03, 0.0, pad_yaw_deg))
    try:
        pilot = fast_pilot(world, tmp_path)
        for action, cell in enumerate([(1, 2), (2, 2)]):
            drop = PadPlacement(0.03, 0.0, pad_yaw_deg).cell_point(layout, cell)
            target = m.DroneTarget(build_id="b", action_id=action, drop_m=drop, drop_yaw_deg=pad_yaw_deg)
            result = pilot.place(target)
            assert result.ok, result.error
        seated = [t for t in world.truth() if t.cell is not None]
        assert sorted((t.cell, t.level) for t in seated) == [((1, 2), 0), ((2, 2), 0)]
        for truth in seated:
            yaw = math.degrees(p.getEulerFromQuaternion(truth.orientation_xyzw)[2])
            assert abs(math.remainder(yaw - pad_yaw_deg, 90.0)) < 2.0, f"{truth.cell} rests {yaw:.1f} deg"
    finally:
        world.close()


@pytest.mark.parametrize(("push_n", "held"), [(0.15, True), (1.5, False)])
def test_a_seated_blocks_magnets_hold_it_against_a_push_weaker_than_their_pull(push_n, held):
    """A 5 g block alone tips over at a push of about 0.025 N on its top; the paper's magnets
    (0.6 N at contact) hold a seated one against a neighbour lowered against it. A push stronger
    than their pull still knocks it, and frees it."""
    from llmdrone.sim.scenes import set_down

    layout = PadLayout(cells=6)
    world = World(layout)
    try:
        x, y = layout.cell_centre_m((2, 2))
        set_down(world, x, y)
        block = next(b for b in world.blocks if b.slot is None)
        assert block.hold is not None, "a block at rest on its hump is seated"
        top = [x, y, layout.block_m]
        for _ in range(round(0.2 * PHYSICS_HZ)):
            p.applyExternalForce(
                block.body, -1, [push_n, 0, 0], top, p.WORLD_FRAME, physicsClientId=world.client
            )
            world.step()
        for _ in range(round(0.5 * PHYSICS_HZ)):
            world.step()
        truth = world.truth()[world.blocks.index(block)]
        moved = float(np.hypot(truth.position_m[0] - x, truth.position_m[1] - y))
        upright = abs(truth.orientation_xyzw[0]) + abs(truth.orientation_xyzw[1]) < 0.02
        assert (moved < 0.001 and upright) == held, f"moved {1000 * moved:.1f} mm, upright: {upright}"
    finally:
        world.close()


def test_the_hanging_magnet_catches_a_block_it_comes_down_on_anywhere_over_its_top(world, layout):
    """With the lab's errors the drone comes down a few millimetres off a slot's middle; a
    magnet that came down on the block's top face catches it, as one over the middle does."""
    link = DirectLink(world, world.drones[0])
    link.connect()
    link.takeoff(0.1, 1.0)
    x, y, _ = layout.supply_slot_m(0)
    off = 0.4 * layout.block_m  # over the top face, 6.4 mm from its middle
    link.go_to((x + off, y, 0.1), 1.0, 0.005, 2.0)
    link.go_to((x + off, y, layout.block_m + layout.tether_m + 0.001), 2.0, 0.002, 2.0)
    assert world.drones[0].held is not None and world.drones[0].held.slot is None


def test_a_scripted_misplacement_leaves_the_supply_alone_and_flies_the_block_a_cell_off(layout, tmp_path):
    """--misplace is an estimate error over the pad. Set as a step at the catch, it jerked the
    drone a cell sideways while its block still sat between its neighbours in the supply, and
    dragged the block across the slot (a build in CI could then neither drop it nor catch again)."""
    world = World(layout, faults=Faults(misplace_block=1, misplace_by_m=(0.0, layout.cell_m)))
    try:
        pilot = fast_pilot(world, tmp_path)
        slot = np.asarray(layout.supply_slot_m(0)[:2])
        dragged: list[float] = []
        step = world.step

        def step_and_watch() -> None:
            step()
            held = world.drones[0].held
            if held is not None and world.position(held)[2] < 1.5 * layout.block_m:
                off = float(np.linalg.norm(world.position(held)[:2] - slot))
                if off < layout.cell_m * 2:  # still in the supply, not coming down on the pad
                    dragged.append(off)

        world.step = step_and_watch
        drop_block(pilot, layout, (1, 1))
        assert dragged and max(dragged) < 0.001, f"the block was dragged {1000 * max(dragged):.1f} mm"
        assert world.block_cells() == [(1, 2)]
    finally:
        world.close()


@pytest.mark.parametrize("surface", ["humps", "flat"])
def test_the_tray_takes_block_after_block_and_the_drone_knows_when_it_did_not(surface, tmp_path):
    """A block left in the tray lands on the ones before it. The tray took only the first one
    (the third time in a lab flight, the drone flew on holding its block and took the loaded
    thrust for its empty one, so that it never caught another); the drone tries again elsewhere
    in the tray, and says so if the block is still under it."""
    layout = PadLayout(cells=6, surface=surface)
    world = World(layout, errors=PRESETS["lab"], seed=0)
    try:
        pilot = fast_pilot(world, tmp_path)
        pilot.ready()
        pilot.refill(m.SupplyRefill())
        pilot._takeoff()
        for slot in range(4):
            pilot._pick(slot)
            assert world.drones[0].held is not None
            assert pilot._leave_in_tray(), f"block {slot + 1}: the drone says the tray took it"
            assert world.drones[0].held is None, f"block {slot + 1} is still under the drone"
        assert not pilot._leave_in_tray(), "nothing was under the drone"
    finally:
        world.close()


def test_with_the_labs_errors_a_pick_catches_its_own_slots_block_not_a_neighbours(tmp_path):
    """The supply's slots are far enough apart for the lab's errors. At 19.05 mm (3 mm between
    blocks) a drone a centimetre off caught the next slot's block, one pick after another, until
    it came to a slot already emptied and failed the build."""
    layout = PadLayout(cells=6)
    world = World(layout, errors=PRESETS["lab"], seed=1)
    try:
        pilot = fast_pilot(world, tmp_path)
        pilot.ready()
        pilot.refill(m.SupplyRefill())
        pilot._takeoff()
        for slot in range(8):
            waiting = {b.body: b.slot for b in world.blocks}
            pilot._pick(slot)
            held = world.drones[0].held
            assert held is not None and waiting[held.body] == slot, f"the pick at slot {slot}"
            assert pilot._leave_in_tray()
    finally:
        world.close()
