"""The sim's speed and the physical errors of its presets.

- Physics real-time factor with no rendering: a drone hovering with a block on its tether, 15
  blocks in the supply (target: 10x or more).
- Camera frames per second at 640x480 and 1280x720, JPEG encoding included, one thread, against
  pybullet's own renderer timed on the same scene in the same run.
- The pick-and-place cycle in sim seconds, and the misplacement rate of each preset: the drone
  actor's own flight code (actors/drone/mission.py) flies the sim's vehicle in this process,
  faster than real time, to every other cell of a 10x10 pad, so that no block lands beside
  another. A misplacement is a block whose centre rests outside its cell.

Run: `python bench/sim.py [--placements 100] [--profile paper]`.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import cast

import cv2
import numpy as np

from llmdrone.actors.drone.mission import Drone
from llmdrone.actors.runtime import Bus
from llmdrone.actors.drone.profile import PROFILES
from llmdrone.actors.drone.record import FlightRecord
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.direct import DirectLink
from llmdrone.sim.engine import scene_boxes
from llmdrone.sim.presets import PRESETS
from llmdrone.sim.render import Renderer
from llmdrone.sim.world import PHYSICS_HZ, World


class QuietBus:
    """The two things the drone's flight code does on the bus: log and publish its events."""

    def log(self, level: str, text: str, **fields: object) -> None:
        pass

    def publish(self, topic: object, message: object) -> None:
        pass


def physics_rtf(seconds: float = 20.0) -> float:
    layout = PadLayout()
    world = World(layout)
    link = DirectLink(world, world.drones[0])
    link.connect()
    link.takeoff(0.1, 1.0)
    x, y, _ = layout.supply_slot_m(0)
    link.go_to((x, y, 0.1), 1.0, 0.01, 2.0)
    link.go_to((x, y, layout.block_m + layout.tether_m), 1.0, 0.002, 2.0)
    link.go_to((x, y, 0.1), 1.0, 0.01, 2.0)
    assert world.drones[0].held is not None, "the bench drone should carry a block"
    steps = round(seconds * PHYSICS_HZ)
    start = time.perf_counter()
    for _ in range(steps):
        world.step()
    wall = time.perf_counter() - start
    world.close()
    return seconds / wall


def frame_rates(width: int, height: int, frames: int = 60) -> tuple[float, float]:
    """(ours, pybullet's) frames per second, JPEG included."""
    cv2.setNumThreads(1)
    layout = PadLayout()
    world = World(layout)
    camera = SimCamera.over(layout, width, height)
    renderer = Renderer(layout, camera)
    boxes = scene_boxes(world)
    start = time.perf_counter()
    for _ in range(frames):
        renderer.render_jpeg(scene_boxes(world), 90)
    ours = frames / (time.perf_counter() - start)
    theirs_frames = 3
    start = time.perf_counter()
    for _ in range(theirs_frames):
        rgb = world.render(width, height, camera.view(), camera.projection())
        cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
    theirs = theirs_frames / (time.perf_counter() - start)
    world.close()
    assert boxes, "the scene has boxes"
    return ours, theirs


def placements(preset: str, count: int, profile: str, seed: int) -> tuple[float, float, list[float]]:
    """(misplacement rate, mean cycle in sim seconds, landing errors in mm)."""
    layout = PadLayout()
    world = World(layout, errors=PRESETS[preset], seed=seed)
    link = DirectLink(world, world.drones[0])
    with tempfile.TemporaryDirectory() as tmp:
        record = FlightRecord(Path(tmp) / "drone.sqlite")
        drone = Drone(cast(Bus, QuietBus()), link, layout, record, PROFILES[profile])
        cells = [(x, y) for y in range(0, layout.cells, 2) for x in range(0, layout.cells, 2)]
        wrong, cycles, errors = 0, [], []
        done = 0
        while done < count:
            world.close()
            world = World(layout, errors=PRESETS[preset], seed=seed + done)
            link = DirectLink(world, world.drones[0])
            drone.link = link
            record.refill()
            for cell in cells[: count - done]:
                x, y = layout.cell_centre_m(cell)
                before = world.t_s
                result = drone.place(m.DroneTarget(build_id=f"b{done}", action_id=done, drop_m=(x, y, 0.0)))
                done += 1
                if not result.ok:
                    wrong += 1
                    continue
                cycles.append(world.t_s - before)
                landed = _landed(world)
                errors.append(1000 * float(np.hypot(landed[0] - x, landed[1] - y)))
                wrong += layout.cell_at(landed[0], landed[1]) != cell
    world.close()
    return wrong / max(done, 1), statistics.mean(cycles), errors


def _landed(world: World) -> tuple[float, float]:
    """Where the block the drone let go last came to rest."""
    for _ in range(PHYSICS_HZ // 2):
        world.step()
    block = max((b for b in world.blocks if b.on_magnet), key=lambda b: b.placed_at_s)
    x, y, _ = world.position(block)
    return float(x), float(y)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--placements", type=int, default=100, help="placements per preset (default 100)")
    parser.add_argument("--profile", default="paper", choices=sorted(PROFILES), help="flight profile (default paper)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()

    print(f"physics real-time factor, no rendering: {physics_rtf():.1f}x")
    for width, height in ((640, 480), (1280, 720)):
        ours, theirs = frame_rates(width, height)
        print(f"camera {width}x{height}: {ours:.0f} fps, pybullet {theirs:.1f} fps, ratio {ours / theirs:.0f}x")
    print(f"\npreset   placements  misplaced  cycle (sim s)  landing error mm (median, p90)  [{args.profile} profile]")
    for preset in PRESETS:
        start = time.perf_counter()
        rate, cycle, errors = placements(preset, args.placements, args.profile, args.seed)
        p50, p90 = np.percentile(errors, [50, 90]) if errors else (float("nan"), float("nan"))
        wall = time.perf_counter() - start
        print(f"{preset:8} {args.placements:10}  {rate:8.1%}  {cycle:13.1f}  {p50:8.1f}, {p90:.1f}   ({wall:.0f} s wall)")


if __name__ == "__main__":
    main()
