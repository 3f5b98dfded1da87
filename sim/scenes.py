"""Blocks set down by hand, with no drone: the scenes that vision's tests and benchmarks score.

A block is taken from the supply, held just above where it would rest, and let go; pybullet then
decides where it settles: on the pad, on another block, or tipped off its edge.
"""

from __future__ import annotations

import math

import pybullet as p

from llmdrone.schemas.messages import BlockTruth
from llmdrone.sim.world import PHYSICS_HZ, World

SETTLE_S = 0.6
DROP_GAP_M = 0.002


def set_down(world: World, x_m: float, y_m: float, yaw_deg: float = 0.0) -> BlockTruth:
    """Let a supply block go just above (x, y), on whatever is there, and return it at rest."""
    if world.supply_left() == 0:
        world.refill()
    block = next(b for b in world.blocks if b.slot is not None)
    b = world.layout.block_m
    below = [
        t.position_m[2] + b / 2
        for t in world.truth()
        if t.cell is not None and math.hypot(t.position_m[0] - x_m, t.position_m[1] - y_m) < b
    ]
    z = max(below, default=0.0) + b / 2 + DROP_GAP_M
    yaw = p.getQuaternionFromEuler([0, 0, math.radians(yaw_deg)])
    client = world.client
    p.resetBasePositionAndOrientation(block.body, [x_m, y_m, z], yaw, physicsClientId=client)
    p.resetBaseVelocity(block.body, [0, 0, 0], [0, 0, 0], physicsClientId=client)
    p.changeDynamics(block.body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=client)
    block.slot, block.on_magnet, block.placed_at_s = None, True, world.t_s
    for _ in range(round(SETTLE_S * PHYSICS_HZ)):
        world.step()
    return world.truth()[world.blocks.index(block)]
