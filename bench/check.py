"""The final whole-pad check, from the view above alone and fused with the sim's oblique camera.

Each pad is an 8x8 pybullet world with two touching rows (six blocks and three beside them) and
one stack of two among them, each block let go a few millimetres off its cell (SCATTER_M) and
left where physics puts it. The sim's truth gives the true belief, blocks per cell by the levels
they rest at; three wrong beliefs are made from it, each a mistake a build's record could hold:
the stack one block short, the stack's top read as a block in the next cell, and a block gone.
Each belief is judged by `verify` in the overhead camera's frame, and again with the oblique
camera's frame through `verify.settle`, as vision's whole-pad check does. A true belief should be
agreed with; a wrong one never.

Run: `python bench/check.py [--pads 10] [--seed 3 [4 ...]] [--oblique 90,65]`.
"""

from __future__ import annotations

import argparse
import json
import random
import time
from collections import Counter

import numpy as np

from llmdrone.actors.vision.pad import decode_jpeg
from llmdrone.actors.vision.state import PadCamera
from llmdrone.actors.vision.verify import settle, verify
from llmdrone.schemas.messages import Cell
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.actor import parse_direction
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import scene_boxes
from llmdrone.sim.render import Renderer
from llmdrone.sim.scenes import set_down
from llmdrone.sim.world import World

LAYOUT = PadLayout(cells=8)
SCATTER_M = 0.0025
"""One sigma of how far a block is let go from its cell's centre."""
BELIEFS = ("true", "stack one short", "stack as a neighbour", "a block gone")


def pad_camera(camera: SimCamera) -> PadCamera:
    rotation, translation = camera.extrinsics()
    return PadCamera(camera.intrinsics(), np.zeros(0), rotation, translation)


def staged_pad(rng: random.Random) -> tuple[World, dict[str, dict[Cell, int]]]:
    """A world of touching rows with one stack of two, and the beliefs to judge in it."""
    world = World(LAYOUT)
    y = rng.randrange(1, 7)
    cells = [(i, y) for i in range(1, 7)] + [(i, y + 1 if y < 6 else y - 1) for i in range(2, 5)]
    stack = rng.choice(cells)
    for cell in [*cells, stack]:
        x, y_m = LAYOUT.cell_centre_m(cell)
        off, angle = abs(rng.gauss(0, SCATTER_M)), rng.uniform(0, 2 * np.pi)
        set_down(world, x + off * np.cos(angle), y_m + off * np.sin(angle))
    truth: dict[Cell, int] = {}
    for block in world.truth():
        if block.cell is not None:
            truth[block.cell] = max(truth.get(block.cell, 0), block.level + 1)
    beliefs = {"true": truth, "a block gone": {c: h for c, h in truth.items() if c != cells[0]}}
    if truth.get(stack) == 2:  # the stack stood (its top can tip off onto a neighbour)
        short = {**truth, stack: 1}
        beside = (
            (stack[0] + 1, stack[1]) if (stack[0] + 1, stack[1]) not in truth else (stack[0], stack[1] + 2)
        )
        beliefs["stack one short"] = short
        beliefs["stack as a neighbour"] = {**short, beside: short.get(beside, 0) + 1}
    return world, beliefs


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--pads", type=int, default=10, help="pads for each seed (default 10)")
    parser.add_argument("--seed", type=int, nargs="+", default=[3, 4, 5], help="default 3 4 5")
    parser.add_argument(
        "--oblique",
        type=parse_direction,
        default=(90.0, 65.0),
        metavar="AZIMUTH,ELEVATION",
        help="default 90,65",
    )
    args = parser.parse_args()
    started = time.monotonic()
    above, side = SimCamera.over(LAYOUT), SimCamera.oblique(LAYOUT, *args.oblique)
    views = [(pad_camera(c), Renderer(LAYOUT, c)) for c in (above, side)]
    agreed: Counter[tuple[str, str]] = Counter()
    judged: Counter[str] = Counter()
    for seed in args.seed:
        rng = random.Random(seed)
        for _ in range(args.pads):
            world, beliefs = staged_pad(rng)
            boxes = scene_boxes(world)
            (above_camera, above_image), (side_camera, side_image) = [
                (camera, decode_jpeg(render.render_jpeg(boxes))) for camera, render in views
            ]
            assert above_image is not None and side_image is not None
            for name, belief in beliefs.items():
                alone = verify(above_image, above_camera, LAYOUT, belief)
                fused, _ = settle(alone, verify(side_image, side_camera, LAYOUT, belief), "oblique")
                judged[name] += 1
                agreed[(name, "one view")] += not alone
                agreed[(name, "two views")] += not fused
            world.close()
    print(f"{'belief':<22} {'pads':>5} {'agreed, one view':>17} {'agreed, two views':>18}")
    for name in BELIEFS:
        print(
            f"{name:<22} {judged[name]:>5} {agreed[(name, 'one view')]:>17} {agreed[(name, 'two views')]:>18}"
        )
    result = {name: {view: agreed[(name, view)] for view in ("one view", "two views")} for name in BELIEFS}
    print(
        json.dumps(
            {"pads": judged["true"], "agreed": result, "seconds": round(time.monotonic() - started, 1)}
        )
    )


if __name__ == "__main__":
    main()
