"""Frames per second of the sim camera: sim/render.py's projective renderer against pybullet's
ER_TINY_RENDERER, on the same scene in the same run. The scene is World's (its supply and its
drone) with 20 more blocks on the pad, some tumbled, and a second drone flying one on a tether.

Each frame is encoded to JPEG (quality 90), as the sim publishes it, except in the row that says
otherwise. OpenCV runs on one thread; to hold numpy and everything else to one core as well, run
`taskset -c 0 python bench/render.py`.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np
import pybullet as p

from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.render import Box, Renderer, RenderOptions, pybullet_boxes
from llmdrone.sim.world import BLOCK_COLOUR, World

RED = (round(BLOCK_COLOUR[0] * 255), round(BLOCK_COLOUR[1] * 255), round(BLOCK_COLOUR[2] * 255))
QUALITY = 90


def extra_boxes(layout: PadLayout, blocks: int, seed: int = 0) -> list[Box]:
    """Blocks scattered over the pad, a third of them tumbled, and a drone holding one by a tether."""
    rng = np.random.default_rng(seed)
    b = layout.block_m
    boxes = []
    for i in range(blocks):
        x, y = rng.uniform(b, layout.size_m - b, 2)
        angles = rng.uniform(-np.pi, np.pi, 3) if i % 3 == 0 else (0.0, 0.0, rng.uniform(-np.pi, np.pi))
        boxes.append(Box((x, y, b), p.getQuaternionFromEuler(angles), (b, b, b), RED))
    x, y, z = layout.size_m / 2, layout.size_m / 3, 0.15
    hook, held = (x, y, z - DRONE_BODY_M[2] / 2), (x, y, z - 0.04 - b / 2)
    boxes.append(Box((x, y, z), (0.0, 0.0, 0.0, 1.0), DRONE_BODY_M, (38, 38, 46)))
    boxes.append(Box.between(hook, (x, y, z - 0.04), 0.002, (90, 90, 90)))
    boxes.append(Box(held, (0.0, 0.0, 0.0, 1.0), (b, b, b), RED))
    return boxes


def add_to_pybullet(world: World, box: Box) -> None:
    rgba = [c / 255 for c in box.rgb] + [1.0]
    half = [s / 2 for s in box.size_m]
    shape = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=world.client)
    p.createMultiBody(0, -1, shape, box.centre_m, box.orientation_xyzw, physicsClientId=world.client)


def fps(frame: Callable[[], object], seconds: float, rounds: int = 5) -> float:
    """The median rate of a few rounds, which a busy machine upsets less than one long run."""
    frame()  # warm up
    rates = []
    for _ in range(rounds):
        count, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds / rounds:
            frame()
            count += 1
        rates.append(count / elapsed)
    return statistics.median(rates)


def pybullet_jpeg(world: World, camera: SimCamera) -> bytes:
    rgb = world.render(camera.width_px, camera.height_px, camera.view(), camera.projection())
    ok, jpeg = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, QUALITY])
    assert ok
    return jpeg.tobytes()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--blocks", type=int, default=20, help="blocks added on the pad")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    layout = PadLayout()
    world = World(layout)
    for box in extra_boxes(layout, args.blocks):
        add_to_pybullet(world, box)
    boxes = pybullet_boxes(world.client)
    noisy = RenderOptions(noise_sigma=3.0, blur_sigma_px=0.8)
    print(f"{len(boxes)} boxes in the scene")
    print(f"{'resolution':<10} {'renderer':<28} {'fps':>8} {'ms/frame':>9} {'KiB/frame':>10}")
    try:
        for w, h in ((640, 480), (1280, 720)):
            camera = SimCamera.over(layout, w, h)
            res = f"{w}x{h}"
            fast, blurred = Renderer(layout, camera), Renderer(layout, camera, noisy)
            runs: dict[str, Callable[[], object]] = {
                "projective, jpeg": functools.partial(fast.render_jpeg, boxes, QUALITY),
                "projective, no jpeg": functools.partial(fast.render, boxes),
                "projective+noise+blur, jpeg": functools.partial(blurred.render_jpeg, boxes, QUALITY),
                "pybullet tiny, jpeg": functools.partial(pybullet_jpeg, world, camera),
            }
            rates = {}
            for name, frame in runs.items():
                rates[name] = fps(frame, args.seconds)
                out = frame()
                size = f"{len(out) / 1024:.0f}" if isinstance(out, bytes) else "-"
                print(f"{res:<10} {name:<28} {rates[name]:8.1f} {1000 / rates[name]:9.2f} {size:>10}")
            ratio = rates["projective, jpeg"] / rates["pybullet tiny, jpeg"]
            print(f"{res:<10} projective/pybullet, jpeg included: {ratio:.0f}x faster")
    finally:
        world.close()


if __name__ == "__main__":
    main()
