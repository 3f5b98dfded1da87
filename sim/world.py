"""The pybullet world: ground, a printed pad with AprilTags, a block supply, and a drone that
carries one block at a time under a magnet.

The drone is kinematic: it flies straight lines at a set speed, and a held block moves with it.
Blocks are real rigid bodies, so a released block falls, bounces and settles under physics.
Only the thread that created a World may call it; pybullet clients are not thread-safe.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from llmdrone.schemas.messages import Cell, Vec3
from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout

PHYSICS_HZ = 240
BLOCK_COLOUR = (0.85, 0.12, 0.1, 1.0)
GRAB_REACH_M = 0.03
"""How close the magnet must come to a block's top to pick it up."""


def pad_texture(layout: PadLayout, px_per_m: float = 800.0) -> np.ndarray:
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


@dataclass
class Block:
    body: int
    held: bool = False


class World:
    def __init__(self, layout: PadLayout) -> None:
        self.layout = layout
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(1 / PHYSICS_HZ, physicsClientId=self.client)
        self._tmp = tempfile.TemporaryDirectory(prefix="llmdrone-sim-")
        self._ground()
        self._pad()
        self.blocks: list[Block] = []
        self.held: Block | None = None
        self.drone_m: Vec3 = self._home()
        self.drone = self._box(DRONE_BODY_M, (0.15, 0.15, 0.18, 1.0), self.drone_m, mass=0.0)
        self._spawn_supply_block()

    # --- bodies ----------------------------------------------------------------------------------

    def _ground(self) -> None:
        shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        visual = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[5, 5, 0.001],
            rgbaColor=[0.45, 0.47, 0.5, 1],
            physicsClientId=self.client,
        )
        p.createMultiBody(0, shape, visual, [0, 0, -0.001], physicsClientId=self.client)

    def _pad(self) -> None:
        """A textured quad lying on the ground, a little above it so that it always draws on top."""
        layout = self.layout
        path = Path(self._tmp.name) / "pad.png"
        cv2.imwrite(str(path), pad_texture(layout))
        lo, hi = -layout.margin_m, layout.size_m + layout.margin_m
        z = 0.0005
        vertices = [[lo, lo, z], [hi, lo, z], [hi, hi, z], [lo, hi, z]]
        uvs = [[0, 0], [1, 0], [1, 1], [0, 1]]
        visual = p.createVisualShape(
            p.GEOM_MESH,
            vertices=vertices,
            indices=[0, 1, 2, 0, 2, 3],
            uvs=uvs,
            normals=[[0, 0, 1]] * 4,
            physicsClientId=self.client,
        )
        body = p.createMultiBody(0, -1, visual, [0, 0, 0], physicsClientId=self.client)
        texture = p.loadTexture(str(path), physicsClientId=self.client)
        p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=self.client)

    def _box(self, size_m: Vec3, rgba: tuple[float, ...], at_m: Vec3, mass: float) -> int:
        half = [s / 2 for s in size_m]
        collision = (
            p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
            if mass > 0
            else -1
        )
        visual = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client
        )
        return p.createMultiBody(mass, collision, visual, at_m, physicsClientId=self.client)

    def _spawn_supply_block(self) -> None:
        x, y, _ = self.layout.supply_position_m()
        b = self.layout.block_m
        body = self._box((b, b, b), BLOCK_COLOUR, (x, y, b / 2), mass=0.01)
        p.changeDynamics(body, -1, lateralFriction=0.9, restitution=0.05, physicsClientId=self.client)
        self.blocks.append(Block(body))

    def _home(self) -> Vec3:
        x, y, _ = self.layout.supply_position_m()
        return (x, y, 0.3)

    # --- the drone -------------------------------------------------------------------------------

    def move_drone_towards(self, target_m: Vec3, step_m: float) -> bool:
        """Move the drone one step along the straight line to a target. True once there."""
        delta = np.subtract(target_m, self.drone_m)
        distance = float(np.linalg.norm(delta))
        if distance <= step_m:
            self.drone_m = tuple(float(v) for v in target_m)  # type: ignore[assignment]
        else:
            self.drone_m = tuple(float(v) for v in self.drone_m + delta * (step_m / distance))  # type: ignore[assignment]
        self._place_drone()
        return distance <= step_m

    def _place_drone(self) -> None:
        p.resetBasePositionAndOrientation(self.drone, self.drone_m, [0, 0, 0, 1], physicsClientId=self.client)
        if self.held is not None:
            x, y, z = self.drone_m
            below = z - DRONE_BODY_M[2] / 2 - self.layout.block_m / 2
            p.resetBasePositionAndOrientation(
                self.held.body, (x, y, below), [0, 0, 0, 1], physicsClientId=self.client
            )
            p.resetBaseVelocity(self.held.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def grab(self) -> str:
        """Switch the magnet on. Returns an error text, empty on success."""
        if self.held is not None:
            return "already holding a block"
        x, y, z = self.drone_m
        magnet_z = z - DRONE_BODY_M[2] / 2
        for block in self.blocks:
            (bx, by, bz), _ = p.getBasePositionAndOrientation(block.body, physicsClientId=self.client)
            top = bz + self.layout.block_m / 2
            if math.hypot(bx - x, by - y) < GRAB_REACH_M and 0 <= magnet_z - top < GRAB_REACH_M:
                block.held = True
                self.held = block
                self._place_drone()
                if block is self.blocks[-1]:
                    self._spawn_supply_block()  # the supply never runs out
                return ""
        return f"no block within {GRAB_REACH_M * 100:.0f} cm of the magnet at {_fmt(self.drone_m)}"

    def release(self) -> str:
        if self.held is None:
            return "not holding a block"
        self.held.held = False
        self.held = None
        return ""

    def step(self) -> None:
        p.stepSimulation(physicsClientId=self.client)
        if self.held is not None:
            self._place_drone()

    # --- what is where ---------------------------------------------------------------------------

    def block_cells(self) -> list[Cell]:
        """The cells of every block resting on the pad, sorted."""
        cells = []
        for block in self.blocks:
            if block.held:
                continue
            (x, y, z), _ = p.getBasePositionAndOrientation(block.body, physicsClientId=self.client)
            cell = self.layout.cell_at(x, y)
            if cell is not None and z < self.layout.block_m:
                cells.append(cell)
        return sorted(cells)

    def render(self, width_px: int, height_px: int, view: list[float], projection: list[float]) -> np.ndarray:
        """An RGB image from a camera."""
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
        self._tmp.cleanup()


def _fmt(v: Vec3) -> str:
    return "(" + ", ".join(f"{c:.3f}" for c in v) + ") m"
