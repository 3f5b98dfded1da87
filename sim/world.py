"""The pybullet world: ground, the printed pad with its AprilTags and magnets, the supply
slots with blocks, and the drones, each with a magnet hanging under it.

Blocks are rigid bodies: they rest, stack, swing and can be knocked. The drones fly by their own
dynamics (sim/flight.py); a held block hangs from its drone on the magnet's tether, a stiff,
damped string, so it swings, and pulls back on the drone with the string's tension.

The magnets are passive, as in the paper: a block attaches when the drone's hanging magnet comes
within reach of its top, and comes off when it is lowered onto the pad (or onto a block on the
pad, or the tray), whose magnets are stronger. On the paper's pad (the pad file's surface
"humps", sim/blocks.py) the pad's and the blocks' magnets pull with a force that falls off with
distance, and the block is the pad's once that pull beats the hanging magnet's hold; on a flat
pad it is the pad's once it comes within DETACH_GAP_M. A switchable magnet, which the paper
names as future work, is an option: then a block attaches and comes off only while the magnet
is on.

Only one thread at a time may call a World; pybullet clients are not thread-safe.
"""

from __future__ import annotations

import math
import random
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pybullet as p

from llmdrone.schemas.messages import BlockTruth, Cell, Vec3
from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout, PadPlacement
from llmdrone.sim.blocks import MARGIN_M, block_shape, hollow_depth_m, magnet_pull_n, pad_humps_shape
from llmdrone.sim.crazyflie import Variable
from llmdrone.sim.flight import Errors, Vehicle
from llmdrone.sim.models import DEFAULT_MODEL, MODELS, Model

PHYSICS_HZ = 240
BLOCK_COLOUR = (0.85, 0.12, 0.1, 1.0)
DRONE_COLOUR = (0.15, 0.15, 0.18, 1.0)
ATTACH_REACH_M = 0.006
"""How close the hanging magnet must come to a block's top face for the block to jump to it."""
DETACH_GAP_M = 0.003
"""How close a held block's bottom must come to a stronger magnet to be pulled off."""
MAGNET_HOLD_N = 0.5
"""The most the hanging magnet holds a block with: ten times a block's weight."""
STRING_STIFFNESS_N_M = 30.0
"""The tether stretches about 1.6 mm under a 5 g block."""
STRING_DAMPING_N_S_M = 0.4
STRING_TWIST_N_M_RAD = 2e-5
"""Torsion of the tether: a held block, about 2e-7 kg m^2 about its vertical axis, turns back
at about 1.5 Hz."""
STRING_TWIST_DAMPING = 3e-6
HELD_SPIN_DAMPING = 0.95
"""pybullet's angular damping of a held block (its default is 0.04)."""
TRAY_RADIUS_M = 0.03
TRAY_RIM_M = 0.02
"""A block lowered to within the tray's rim comes off the drone's magnet, on the floor or on the
blocks left before it."""
SCRIPTED_DRIFT_M_S = 0.05
"""How fast --misplace's estimate error comes and goes: a cell in about 0.4 s."""
SUPPLY_CLEARANCE_M = 0.005
"""How far over the supply's blocks a caught block's bottom is before that error comes in."""
SWAP_BELOW_V = 3.7
"""The operator swaps a battery that reads below this, the drone actor's lowest take-off voltage
(FlightProfile.min_takeoff_v), or that the firmware calls low."""
PULL_FOR_S = 3.0
"""A block let go is pulled by the magnets near it for this long, by when it has settled; after
that, gravity and the humps hold it, and the sim spends no time on it until it is knocked."""
APPLIED_PULL_MAX_N = 0.1
"""The most of a magnet's pull that is applied to a block: twice its weight. Whether the pad
takes a block goes by the whole pull; applied whole, a pull of 25 times a block's weight over
the last millimetre slams it onto its hump, and pybullet's contacts at 240 Hz then throw it and
the block under it off their humps."""
STIRRED_M_S = 1e-4
"""A block at rest moving faster than this has been knocked, and its magnet holds it again."""
PULL_REACH_M = 0.012
"""Beyond this a magnet's pull (under 0.4% of its pull at contact) is left out."""
SEATED_M = 0.0015
"""A block at rest whose magnet is this close to the one under it (its cell's on the pad, or the
top of the block it sits on) is seated: the two magnets hold it where it sits."""
AT_REST_M_S = 0.002
""""At rest", for seating: pybullet's contacts leave a settled block trembling below this."""

MagnetKind = Literal["passive", "switchable"]


def pad_texture(layout: PadLayout, px_per_m: float = 2400.0) -> np.ndarray:
    """The printed pad as a BGR image, row 0 at the pad's top edge: grid lines and four tags."""
    margin = layout.margin_m
    side_m = layout.size_m + 2 * margin
    side_px = round(side_m * px_per_m)
    image = np.full((side_px, side_px, 3), 255, np.uint8)

    def to_px(x_m: float, y_m: float) -> tuple[int, int]:
        return round((x_m + margin) * px_per_m), round((side_m - (y_m + margin)) * px_per_m)

    line_px = max(2, round(layout.cell_m * px_per_m * 0.06))
    for i in range(layout.cells + 1):
        t = i * layout.cell_m
        cv2.line(image, to_px(t, 0), to_px(t, layout.size_m), (150, 150, 150), line_px)
        cv2.line(image, to_px(0, t), to_px(layout.size_m, t), (150, 150, 150), line_px)

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    tag_px = round(layout.tag_m * px_per_m)
    for tag_id, (cx, cy) in layout.tag_centres_m().items():
        tag = cv2.aruco.generateImageMarker(dictionary, tag_id, tag_px)
        x0, y0 = to_px(cx - layout.tag_m / 2, cy + layout.tag_m / 2)
        image[y0 : y0 + tag_px, x0 : x0 + tag_px] = tag[:, :, None]
    return image


ORIGIN_TAG_BORDER = 1.5
"""The origin tag is printed on a white square this many times its side, for the detector's sake."""


def origin_tag_texture(layout: PadLayout, px_per_m: float = 2400.0) -> np.ndarray:
    """The printed origin tag as a BGR image, row 0 at the tag's top: a white square with the tag
    in its middle (see ORIGIN_TAG_BORDER). The image spans the white square exactly, and every bit
    of the tag's 8 is a whole number of pixels, so that the tag keeps its size and place exactly."""
    bit_px = max(1, round(layout.origin_tag_size_m * px_per_m / 8))
    tag_px, side_px = 8 * bit_px, 12 * bit_px
    image = np.full((side_px, side_px, 3), 255, np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    tag = cv2.aruco.generateImageMarker(dictionary, layout.origin_tag_id, tag_px)
    at = 2 * bit_px
    image[at : at + tag_px, at : at + tag_px] = tag[:, :, None]
    return image


def origin_tag_plane(layout: PadLayout) -> np.ndarray:
    """The 3x3 homogeneous transform of floor points from the origin tag's frame (its centre, x
    to its right, y to its top) to the world's."""
    x, y, _ = layout.origin_tag_centre_m()
    return np.array(PadPlacement(x, y, layout.origin_tag_yaw_deg).plane())


@dataclass
class Block:
    body: int
    slot: int | None = None
    """The supply slot it waits in, until it is picked."""
    held_by: int | None = None
    """The drone whose magnet holds it."""
    on_magnet: bool = False
    """Let go onto the pad, a block on the pad, or the tray."""
    placed_at_s: float = 0.0
    """Sim time it was let go."""
    caught_yaw: float = 0.0
    """Its heading from the drone's when the magnet caught it, which the string's twist holds it
    to: a drone that turns turns its block."""
    hold: Hold | None = None
    """The magnets that hold it seated, once it is."""


@dataclass(frozen=True)
class Hold:
    """A seated block's magnet held to the one under it: a pybullet point-to-point constraint
    whose force is capped at the magnets' pull for how far apart they have been pushed, so that
    a knock stronger than that moves the block, and one that parts them by more than the pull's
    reach frees it."""

    constraint: int
    under: int
    """The body of the block it sits on, or -1 for the pad."""
    at: tuple[float, float, float]
    """Where its magnet sat when it was seated: in the world for the pad, else in the frame of
    the block under it."""


@dataclass
class Drone:
    vehicle: Vehicle
    home_m: Vec3
    magnet: MagnetKind = "passive"
    magnet_on: bool = True
    held: Block | None = None
    pickups: int = 0
    body: int = -1
    """A visual-only body, for pybullet's own renderer."""
    skip_attach_until_clear: bool = False
    misplacing: bool = False
    """The held block is --misplace's: the estimate error comes in once it clears the supply."""
    scripted_error_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Where the vehicle's scripted estimate error drifts to."""
    landed_low_since_s: float | None = None
    """Since when it has sat landed on a low battery, for the operator who swaps it."""

    @property
    def position_m(self) -> Vec3:
        x, y, z = self.vehicle.position_m
        return (float(x), float(y), float(z))

    @property
    def anchor_m(self) -> np.ndarray:
        """Where the tether hangs from: under the airframe, its resting height below the deck."""
        return self.vehicle.position_m - np.array([0.0, 0.0, self.vehicle.model.rest_height_m])

    @property
    def body_m(self) -> Vec3:
        """The centre of the airframe's box as drawn: at its anchor. Landed, half the box is under
        the floor, where no camera sees it; drawn standing on the floor instead, its box covers
        supply blocks beside it, and the sim's painter's renderer (sim/render.py), which orders
        boxes by their centres, draws that cover unlike pybullet's depth buffer."""
        x, y, z = self.anchor_m
        return (float(x), float(y), float(z))

    def magnet_m(self, tether_m: float) -> np.ndarray:
        return self.anchor_m - np.array([0.0, 0.0, tether_m])


def magnet_params(drone: Drone) -> list[Variable]:
    """The firmware parameter of a switchable magnet's deck; a passive magnet has none."""
    if drone.magnet != "switchable":
        return []

    def switch(value: float) -> None:
        drone.magnet_on = bool(value)

    return [Variable("magnet", "active", "uint8_t", lambda: float(drone.magnet_on), switch)]


@dataclass
class Faults:
    """Scripted faults, for tests that need an exact one."""

    misplace_block: int = 0
    """Fly the Nth block (counting from 1) to the wrong cell, by misplace_by_m."""
    misplace_by_m: tuple[float, float] = (0.0, 0.0)
    miss_pickup: int = 0
    """The magnet fails to catch at the Nth pickup attempt (counting from 1)."""
    attempts: int = 0
    rng: random.Random = field(default_factory=random.Random)


class World:
    def __init__(
        self,
        layout: PadLayout,
        drones: int = 1,
        errors: Errors | None = None,
        seed: int = 0,
        magnet: MagnetKind = "passive",
        faults: Faults | None = None,
        battery_charge: float = 1.0,
        battery_ah: float | None = None,
        pad_pose: PadPlacement | None = None,
        battery_swap_s: float = 0.0,
        model: Model | None = None,
    ) -> None:
        """battery_ah: the battery's capacity, the model's own by default. battery_swap_s: an
        operator puts a fresh battery in a drone that has sat landed on a low one this long
        (seconds of sim time); 0, nobody does."""
        self.model = model or MODELS[DEFAULT_MODEL]
        self.layout = layout
        self.battery_swap_s = battery_swap_s
        self.pad_pose = pad_pose or PadPlacement()
        self.faults = faults or Faults()
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(1 / PHYSICS_HZ, physicsClientId=self.client)
        # pybullet reads meshes and textures as each is made: the files need not outlive this
        with tempfile.TemporaryDirectory(prefix="llmdrone-sim-") as tmp:
            files = Path(tmp)
            self._block_shape = block_shape(self.client, layout, files) if layout.surface == "humps" else -1
            self._ground()
            self._pad(files)
            self._origin_tag(files)
        self.blocks: list[Block] = []
        self.refill()
        self.drones = [
            self._drone(
                i, errors or Errors(), random.Random(seed * 1000 + i), magnet, battery_charge, battery_ah
            )
            for i in range(drones)
        ]
        self.t_s = 0.0

    # --- bodies ----------------------------------------------------------------------------------

    def _ground(self) -> None:
        # Blocks rest on the plane at z = 0, where the pad is printed and where vision's model of a
        # block puts its base; the slab drawn for the floor lies just under it.
        shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        visual = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[5, 5, 0.001],
            visualFramePosition=[0, 0, -0.001],
            rgbaColor=[0.45, 0.47, 0.5, 1],
            physicsClientId=self.client,
        )
        body = p.createMultiBody(0, shape, visual, [0, 0, 0], physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=self.client)

    def _pad(self, files: Path) -> None:
        """A textured quad lying on the ground at the pad's pose, a little above the ground so
        that it always draws on top."""
        layout = self.layout
        lo, hi = -layout.margin_m, layout.size_m + layout.margin_m
        pose = self.pad_pose
        self._printed_quad(
            files / "pad.png", pad_texture(layout), lo, hi, (pose.x_m, pose.y_m), pose.quaternion()
        )
        if layout.surface == "humps":
            shape = pad_humps_shape(self.client, layout, files)
            body = p.createMultiBody(
                0, shape, -1, [pose.x_m, pose.y_m, 0], pose.quaternion(), physicsClientId=self.client
            )
            p.changeDynamics(
                body, -1, lateralFriction=0.9, collisionMargin=MARGIN_M, physicsClientId=self.client
            )

    def _origin_tag(self, files: Path) -> None:
        """The world's origin tag, printed on the floor beside the pad."""
        layout = self.layout
        half = layout.origin_tag_size_m * ORIGIN_TAG_BORDER / 2
        x, y, _ = layout.origin_tag_centre_m()
        turn = PadPlacement(yaw_deg=layout.origin_tag_yaw_deg).quaternion()
        self._printed_quad(files / "origin-tag.png", origin_tag_texture(layout), -half, half, (x, y), turn)

    def _printed_quad(
        self,
        path: Path,
        image: np.ndarray,
        lo: float,
        hi: float,
        at_m: tuple[float, float],
        orientation_xyzw: tuple[float, float, float, float],
    ) -> None:
        cv2.imwrite(str(path), image)
        z = 0.0005
        visual = p.createVisualShape(
            p.GEOM_MESH,
            vertices=[[lo, lo, z], [hi, lo, z], [hi, hi, z], [lo, hi, z]],
            indices=[0, 1, 2, 0, 2, 3],
            uvs=[[0, 0], [1, 0], [1, 1], [0, 1]],
            normals=[[0, 0, 1]] * 4,
            physicsClientId=self.client,
        )
        body = p.createMultiBody(
            0, -1, visual, [at_m[0], at_m[1], 0], orientation_xyzw, physicsClientId=self.client
        )
        texture = p.loadTexture(str(path), physicsClientId=self.client)
        p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=self.client)

    def _box(self, size_m: Vec3, rgba: tuple[float, ...], at_m: Vec3, mass: float) -> int:
        """A body drawn as a box: a block (with the block's shape on a pad of humps), or, with no
        mass, the drone's body, which nothing collides with."""
        half = [s / 2 for s in size_m]
        collision = -1
        if mass > 0:
            collision = self._block_shape
            if collision < 0:
                collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        visual = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client
        )
        return p.createMultiBody(mass, collision, visual, at_m, physicsClientId=self.client)

    def refill(self) -> int:
        """Put a block in every empty supply slot; returns how many were added."""
        taken = {b.slot for b in self.blocks if b.slot is not None}
        b = self.layout.block_m
        added = 0
        for slot in range(self.layout.supply_slots):
            if slot in taken:
                continue
            x, y, _ = self.layout.supply_slot_m(slot)
            body = self._box((b, b, b), BLOCK_COLOUR, (x, y, b / 2), mass=self.layout.block_kg)
            p.changeDynamics(
                body,
                -1,
                lateralFriction=0.9,
                restitution=0.05,
                linearDamping=0.2,
                physicsClientId=self.client,
            )
            if self._block_shape >= 0:
                # pybullet takes a compound's inertia from its bounding box; a cube's is right.
                # A block at rest sleeps: six convex parts on the floor cost ten times a box.
                inertia = self.layout.block_kg * b * b / 6
                p.changeDynamics(
                    body,
                    -1,
                    localInertiaDiagonal=[inertia] * 3,
                    collisionMargin=MARGIN_M,
                    activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,
                    physicsClientId=self.client,
                )
            self.blocks.append(Block(body, slot=slot))
            added += 1
        return added

    def _drone(
        self,
        index: int,
        errors: Errors,
        rng: random.Random,
        magnet: MagnetKind,
        charge: float,
        capacity_ah: float | None,
    ) -> Drone:
        hx, hy, hz = self.layout.home_m
        home = (hx, hy + 0.12 * index, hz)
        resting = np.array([hx, hy + 0.12 * index, hz + self.model.rest_height_m])
        vehicle = Vehicle(position_m=resting, errors=errors, rng=rng, model=self.model)
        vehicle.battery.charge = charge
        if capacity_ah is not None:
            vehicle.battery.capacity_ah = capacity_ah
        drone = Drone(vehicle, home, magnet=magnet, magnet_on=magnet == "passive")
        drone.body = self._box(DRONE_BODY_M, DRONE_COLOUR, drone.body_m, mass=0.0)
        return drone

    @property
    def drone_m(self) -> Vec3:
        return self.drones[0].position_m

    # --- stepping --------------------------------------------------------------------------------

    def step(self) -> None:
        dt = 1 / PHYSICS_HZ
        for drone in self.drones:
            self._drift_scripted_error(drone, dt)
            drone.vehicle.step(dt, self._string(drone))
            self._swap_flat_battery(drone)
        pulls = self._pull_magnets() if self.layout.surface == "humps" else {}
        if self.layout.surface == "humps":
            self._hold_seated()
        p.stepSimulation(physicsClientId=self.client)
        self.t_s += dt
        for block in self.blocks:
            if block.body in pulls and block.held_by is None and not block.on_magnet:
                block.on_magnet = pulls[block.body] > MAGNET_HOLD_N or self._over_tray(block)
        for drone in self.drones:
            self._magnet(drone, pulls)

    def _swap_flat_battery(self, drone: Drone) -> None:
        vehicle = drone.vehicle
        flat = vehicle.battery.low or vehicle.battery.voltage < SWAP_BELOW_V
        if not self.battery_swap_s or not flat or vehicle.motors_on or drone.held:
            drone.landed_low_since_s = None
        elif drone.landed_low_since_s is None:
            drone.landed_low_since_s = self.t_s
        elif self.t_s - drone.landed_low_since_s >= self.battery_swap_s:
            vehicle.swap_battery()
            drone.landed_low_since_s = None

    def _pull_magnets(self) -> dict[int, float]:
        """Apply the magnets' pulls on every block that is held or was let go in the last
        PULL_FOR_S: each is pulled by the pad's magnet of the cell under it and by the top
        magnets of the blocks under it. Returns the strongest pull on each, by its body."""
        layout, c = self.layout, self.client
        moving = [
            b
            for b in self.blocks
            if b.slot is None
            and (b.held_by is not None or self.t_s - b.placed_at_s < PULL_FOR_S or self._stirred(b))
        ]
        if not moving:
            return {}
        half, hump = layout.block_m / 2, layout.hump_height_m
        resting = [b for b in self.blocks if b.on_magnet and b.held_by is None]
        tops = [(b, self._point_on(b, half + hump)) for b in resting]
        pose = self.pad_pose
        strongest: dict[int, float] = {}
        for block in moving:
            magnet = self._point_on(block, -half + hollow_depth_m(layout))
            centre = self._point_on(block, 0.0).tolist()
            targets: list[np.ndarray] = []
            cell = layout.cell_at(*pose.to_pad(magnet[0], magnet[1]))
            if cell is not None:
                targets.append(np.array([*pose.to_world(*layout.cell_centre_m(cell)), hump]))
            targets += [top for other, top in tops if other is not block]
            best = 0.0
            for at in targets:
                along = at - magnet
                distance = float(np.linalg.norm(along))
                if distance > PULL_REACH_M or distance == 0:
                    continue
                pull = magnet_pull_n(layout, distance)
                best = max(best, pull)
                force = (min(pull, APPLIED_PULL_MAX_N) / distance) * along
                # At the block's centre, so that the pull seats it without tipping it. The block
                # below feels the same pull upwards, but its own magnet holds it down at least as
                # hard: that is left out, so that what rests on the pad stays there.
                p.applyExternalForce(block.body, -1, force.tolist(), centre, p.WORLD_FRAME, physicsClientId=c)
            strongest[block.body] = best
        return strongest

    def _hold_seated(self) -> None:
        """The magnets of a seated block hold it with up to their pull at contact, twelve times
        its weight, as the paper's do: a neighbour lowered against it, or a block landing on its
        edge, does not tip it over as easily as its weight alone would let it. (A pull applied as
        a force is capped at APPLIED_PULL_MAX_N; a constraint holds a block that is already
        seated without that force's kick.) A knock that parts the magnets by more than their
        reach frees the block, and the pull seats it again if it comes to rest on a hump."""
        layout, c = self.layout, self.client
        magnet_at = -layout.block_m / 2 + hollow_depth_m(layout)
        for block in self.blocks:
            free = block.held_by is not None or not block.on_magnet or block.slot is not None
            if free and block.hold is None:
                continue
            magnet = self._point_on(block, magnet_at)
            if block.hold is not None:
                apart = float(np.linalg.norm(magnet - self._hold_point(block.hold)))
                if free or apart > layout.magnet_reach_m:
                    p.removeConstraint(block.hold.constraint, physicsClientId=c)
                    block.hold = None
                else:
                    p.changeConstraint(
                        block.hold.constraint, maxForce=magnet_pull_n(layout, apart), physicsClientId=c
                    )
                continue
            if self._speed(block) > AT_REST_M_S:
                continue
            under = self._magnet_under(block, magnet)
            if under is not None:
                block.hold = self._seat(block, magnet, under)

    def _magnet_under(self, block: Block, magnet: np.ndarray) -> int | None:
        """What a block's magnet is seated on, within SEATED_M: a block's top magnet (its body),
        the pad's magnet of its cell (-1), or nothing (None)."""
        layout = self.layout
        top = layout.block_m / 2 + layout.hump_height_m
        for other in self.blocks:
            if (
                other is not block
                and other.on_magnet
                and other.held_by is None
                and np.linalg.norm(magnet - self._point_on(other, top)) < SEATED_M
            ):
                return other.body
        cell = layout.cell_at(*self.pad_pose.to_pad(magnet[0], magnet[1]))
        if cell is None:
            return None
        pad_magnet = np.array([*self.pad_pose.to_world(*layout.cell_centre_m(cell)), layout.hump_height_m])
        return -1 if np.linalg.norm(magnet - pad_magnet) < SEATED_M else None

    def _seat(self, block: Block, magnet: np.ndarray, under: int) -> Hold:
        c = self.client
        position, orientation = p.getBasePositionAndOrientation(block.body, physicsClientId=c)
        to_block = p.invertTransform(position, orientation)
        mine = p.multiplyTransforms(*to_block, magnet.tolist(), [0, 0, 0, 1])[0]
        at = tuple(float(v) for v in magnet)
        if under >= 0:
            below = p.invertTransform(*p.getBasePositionAndOrientation(under, physicsClientId=c))
            at = tuple(float(v) for v in p.multiplyTransforms(*below, magnet.tolist(), [0, 0, 0, 1])[0])
        constraint = p.createConstraint(
            block.body, -1, under, -1, p.JOINT_POINT2POINT, [0, 0, 0], mine, at, physicsClientId=c
        )
        p.changeConstraint(constraint, maxForce=self.layout.magnet_pull_n, physicsClientId=c)
        return Hold(constraint, under, at)  # type: ignore[arg-type]

    def _hold_point(self, hold: Hold) -> np.ndarray:
        """Where a hold keeps a block's magnet, in the world."""
        if hold.under < 0:
            return np.asarray(hold.at)
        pose = p.getBasePositionAndOrientation(hold.under, physicsClientId=self.client)
        return np.asarray(p.multiplyTransforms(*pose, hold.at, [0, 0, 0, 1])[0])

    def _speed(self, block: Block) -> float:
        velocity, _ = p.getBaseVelocity(block.body, physicsClientId=self.client)
        return float(np.linalg.norm(velocity))

    def _stirred(self, block: Block) -> bool:
        return self._speed(block) > STIRRED_M_S

    def _point_on(self, block: Block, height_m: float) -> np.ndarray:
        """A point on a block's vertical axis, height_m above its centre, in the world."""
        position, orientation = p.getBasePositionAndOrientation(block.body, physicsClientId=self.client)
        axis = np.reshape(p.getMatrixFromQuaternion(orientation), (3, 3))[:, 2]
        return np.asarray(position) + height_m * axis

    def _string(self, drone: Drone) -> np.ndarray:
        """The tether as a stiff, damped string from the drone to the held block's top: it pulls
        when stretched and goes slack otherwise. Applies its pull to the block (pybullet clears
        applied forces after each step) and returns the opposite pull on the drone."""
        block = drone.held
        if block is None:
            return np.zeros(3)
        c = self.client
        position, orientation = p.getBasePositionAndOrientation(block.body, physicsClientId=c)
        velocity, spin = p.getBaseVelocity(block.body, physicsClientId=c)
        self._untwist(block, orientation, spin, drone.vehicle.yaw_rad)
        rotation = np.reshape(p.getMatrixFromQuaternion(orientation), (3, 3))
        arm = rotation @ np.array([0.0, 0.0, self.layout.block_m / 2])
        top = np.asarray(position) + arm
        top_velocity = np.asarray(velocity) + np.cross(spin, arm)
        along = drone.anchor_m - top
        length = float(np.linalg.norm(along))
        if length <= self.layout.tether_m or length == 0:
            return np.zeros(3)
        unit = along / length
        closing = float((drone.vehicle.velocity_m_s - top_velocity) @ unit)
        tension = STRING_STIFFNESS_N_M * (length - self.layout.tether_m) + STRING_DAMPING_N_S_M * closing
        if tension <= 0:
            return np.zeros(3)
        if tension > MAGNET_HOLD_N:
            # Yanked harder than the magnet holds: the block comes off.
            self._let_go(drone, on_magnet=False)
            return np.zeros(3)
        pull = tension * unit
        p.applyExternalForce(block.body, -1, pull.tolist(), top.tolist(), p.WORLD_FRAME, physicsClientId=c)
        return -pull

    def _untwist(
        self, block: Block, orientation: tuple[float, ...], spin: tuple[float, ...], drone_yaw: float
    ) -> None:
        """The string resists twisting: a held block turns back towards the heading from the
        drone's it was caught at, or its corners, wider than its sides, would not fit between its
        neighbours."""
        yaw = p.getEulerFromQuaternion(orientation)[2]
        twist = math.remainder(yaw - drone_yaw - block.caught_yaw, 2 * math.pi)
        torque = -STRING_TWIST_N_M_RAD * twist - STRING_TWIST_DAMPING * spin[2]
        p.applyExternalTorque(block.body, -1, [0.0, 0.0, torque], p.WORLD_FRAME, physicsClientId=self.client)

    def _magnet(self, drone: Drone, pulls: dict[int, float]) -> None:
        held = drone.held
        if held is not None:
            off = drone.magnet == "switchable" and not drone.magnet_on
            if self.layout.surface == "humps":
                # The pull seats a block let go over the pad, and the next step says so.
                if off or pulls.get(held.body, 0.0) > MAGNET_HOLD_N or self._over_tray(held):
                    self._let_go(drone, on_magnet=self._over_tray(held))
            elif off or self._pulled_off(held):
                self._let_go(drone)
            return
        if not drone.magnet_on:
            return
        magnet = drone.magnet_m(self.layout.tether_m)
        near = self._block_in_reach(magnet)
        if near is None:
            if drone.skip_attach_until_clear and not self._any_block_near(magnet, 0.03):
                drone.skip_attach_until_clear = False
            return
        if drone.skip_attach_until_clear:
            return
        self.faults.attempts += 1
        if self.faults.attempts == self.faults.miss_pickup:
            drone.skip_attach_until_clear = True  # the magnet slips past this time
            return
        self._attach(drone, near)

    def _block_in_reach(self, magnet: np.ndarray) -> Block | None:
        """The free block whose top face the hanging magnet has come nearest, within
        ATTACH_REACH_M, or down onto: anywhere over the face, not only over its middle."""
        half = self.layout.block_m / 2
        best: tuple[float, Block | None] = (ATTACH_REACH_M, None)
        for block in self.blocks:
            if block.held_by is not None or block.on_magnet:
                continue
            position, orientation = p.getBasePositionAndOrientation(block.body, physicsClientId=self.client)
            yaw = p.getEulerFromQuaternion(orientation)[2]
            dx, dy, dz = magnet - (np.asarray(position) + np.array([0.0, 0.0, half]))
            along = abs(math.cos(yaw) * dx + math.sin(yaw) * dy) - half
            across = abs(-math.sin(yaw) * dx + math.cos(yaw) * dy) - half
            distance = math.hypot(max(along, 0.0), max(across, 0.0), max(dz, 0.0))
            if distance < best[0] and dz > -half:
                best = (distance, block)
        return best[1]

    def _any_block_near(self, magnet: np.ndarray, distance_m: float) -> bool:
        return any(
            np.linalg.norm(magnet - self.position(b)) < distance_m for b in self.blocks if not b.on_magnet
        )

    def _attach(self, drone: Drone, block: Block) -> None:
        # Two flat magnets face to face resist twisting: a held block barely spins on its string.
        # It never sleeps: pybullet would not wake it for the string's pull.
        p.changeDynamics(
            block.body,
            -1,
            angularDamping=HELD_SPIN_DAMPING,
            activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING | p.ACTIVATION_STATE_WAKE_UP,
            physicsClientId=self.client,
        )
        block.held_by, block.slot = self.drones.index(drone), None
        _, orientation = p.getBasePositionAndOrientation(block.body, physicsClientId=self.client)
        block.caught_yaw = p.getEulerFromQuaternion(orientation)[2] - drone.vehicle.yaw_rad
        drone.held = block
        drone.pickups += 1
        drone.misplacing = drone.pickups == self.faults.misplace_block

    def _drift_scripted_error(self, drone: Drone, dt: float) -> None:
        """--misplace's estimate error comes in once the caught block has cleared the supply and
        goes once it is let go, each at a bounded rate, as a Lighthouse estimate drifts. A step at
        the catch jerked the drone sideways while its block sat between its neighbours."""
        held, half = drone.held, self.layout.block_m / 2
        cleared = held is not None and self._point_on(held, -half)[2] > 2 * half + SUPPLY_CLEARANCE_M
        if drone.misplacing and cleared:
            dx, dy = self.faults.misplace_by_m
            # The estimate is off by the opposite amount, so the drone flies the block that far off.
            drone.scripted_error_m = np.array([-dx, -dy, 0.0])
            drone.misplacing = False
        offset = drone.vehicle.scripted_offset_m
        gap = drone.scripted_error_m - offset
        distance = float(np.linalg.norm(gap))
        if distance > 0:
            drift = min(distance, SCRIPTED_DRIFT_M_S * dt)
            drone.vehicle.scripted_offset_m = offset + gap * (drift / distance)

    def _let_go(self, drone: Drone, on_magnet: bool = True) -> None:
        assert drone.held is not None
        p.changeDynamics(
            drone.held.body,
            -1,
            angularDamping=0.04,
            activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING | p.ACTIVATION_STATE_WAKE_UP,
            physicsClientId=self.client,
        )
        drone.held.held_by = None
        drone.held.on_magnet = on_magnet
        drone.held.placed_at_s = self.t_s
        drone.held = None
        drone.misplacing = False
        drone.scripted_error_m = np.zeros(3)

    def _over_tray(self, block: Block) -> bool:
        """Whether a block has come down into the tray, a magnet stronger than the drone's in a
        bin whose rim stands TRAY_RIM_M high: onto its floor, or onto a block left there before."""
        wx, wy, z = self.position(block)
        tx, ty, tz = self.layout.tray_m
        return math.hypot(wx - tx, wy - ty) < TRAY_RADIUS_M and z - self.layout.block_m / 2 - tz < TRAY_RIM_M

    def _pulled_off(self, block: Block) -> bool:
        """On a flat pad: whether a held block has come down onto a magnet that is stronger than
        the drone's, the tray's, the pad's or a block's on it."""
        if self._over_tray(block):
            return True
        layout = self.layout
        wx, wy, z = self.position(block)
        x, y = self.pad_pose.to_pad(wx, wy)
        bottom = z - layout.block_m / 2
        over_pad = -layout.margin_m <= x <= layout.size_m + layout.margin_m and (
            -layout.margin_m <= y <= layout.size_m + layout.margin_m
        )
        if over_pad and bottom < DETACH_GAP_M:
            return True
        for other in self.blocks:
            if other is block or not other.on_magnet:
                continue
            ox, oy, oz = self.position(other)
            if (
                math.hypot(wx - ox, wy - oy) < layout.block_m * 0.6
                and 0 <= bottom - (oz + layout.block_m / 2) < DETACH_GAP_M
            ):
                return True
        return False

    def position(self, block: Block) -> np.ndarray:
        return np.array(p.getBasePositionAndOrientation(block.body, physicsClientId=self.client)[0])

    # --- what is where ---------------------------------------------------------------------------

    def supply_left(self) -> int:
        return sum(1 for b in self.blocks if b.slot is not None)

    def truth(self) -> list[BlockTruth]:
        """Every block: where it is, its cell and stack level when it rests on the pad."""
        layout = self.layout
        out = []
        for block in self.blocks:
            position, orientation = p.getBasePositionAndOrientation(block.body, physicsClientId=self.client)
            x, y, z = position
            on_pad = self.pad_pose.to_pad(x, y)
            cell = layout.cell_at(*on_pad) if block.on_magnet and block.held_by is None else None
            level = max(0, round((z - layout.block_m / 2) / layout.block_m))
            out.append(
                BlockTruth(
                    position_m=(x, y, z),
                    orientation_xyzw=tuple(orientation),
                    cell=cell,
                    level=level,
                    held=block.held_by is not None,
                )
            )
        return out

    def block_cells(self) -> list[Cell]:
        """The cells of every block resting on the pad, sorted."""
        return sorted(b.cell for b in self.truth() if b.cell is not None)

    def render(self, width_px: int, height_px: int, view: list[float], projection: list[float]) -> np.ndarray:
        """An RGB image from pybullet's own renderer: slow, kept to check the fast one against."""
        for drone in self.drones:
            p.resetBasePositionAndOrientation(
                drone.body, drone.body_m, [0, 0, 0, 1], physicsClientId=self.client
            )
        _, _, rgba, _, _ = p.getCameraImage(
            width_px,
            height_px,
            view,
            projection,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=[0.3, -0.4, 1.0],
            physicsClientId=self.client,
        )
        return np.reshape(np.asarray(rgba, np.uint8), (height_px, width_px, 4))[:, :, :3]

    def close(self) -> None:
        p.disconnect(physicsClientId=self.client)
