"""The sim's speed, its CRTP connect time, and the physical errors of its presets.

- Physics real-time factor with no rendering: a drone hovering with a block on its tether and
  14 blocks left in the supply (target: 10x or more).
- Camera frames per second at 640x480 and 1280x720, JPEG encoding included, one thread, against
  pybullet's own renderer (ER_TINY_RENDERER) on the same scene in the same run.
- Connect cycles: a sim Crazyflie served over CRTP/UDP in this process, its world stepped in
  real time on a thread, and stock cflib opening the link, waiting until it is fully connected
  and closing it, again and again; the TOC cache is cold only for the first cycle.
- The pick-and-place cycle in sim seconds, and the misplacement rate of each preset: the drone
  actor's own flight code (actors/drone/mission.py) flies the sim's vehicle in this process,
  faster than real time. Each flight is a fresh world: take off (which draws the estimate's
  bias anew), place FLIGHT_BLOCKS blocks, land. With `--cells touching` (the default) each
  flight builds TOUCHING_PATCH, blocks side by side as designs put them, somewhere else on the
  10x10 pad; with `--cells spaced` the flights take turns over every other cell, so that no
  block lands beside another. A misplacement is a block whose centre, once at rest, lies
  outside its cell; an action the drone reports failed is counted apart, and ends its flight.
  With `--perfect-estimate` the presets keep their draughts but lose the estimate's bias and
  wander: the most that correcting the drone's estimate from the camera before a drop-off could
  buy, since a camera sees where the drone is and not what pushes it.

The timings run first, alone; then the presets fly in parallel processes (--jobs), which is
fair to them because they count sim seconds.

Run: `python bench/sim.py [--placements 100] [--cells touching|spaced] [--profile paper] [--seed 1]
[--connects 100] [--perfect-estimate]`.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import pybullet as p

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench/direct.py, run as a file

from bench.direct import DirectLink
from llmdrone.actors.drone.cflink import open_link, stop_pings
from llmdrone.actors.drone.mission import Drone
from llmdrone.actors.drone.profile import PROFILES, FlightProfile
from llmdrone.actors.drone.record import FlightRecord
from llmdrone.actors.runtime import Bus
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.crazyflie import Crazyflie
from llmdrone.sim.crtp import UdpLink
from llmdrone.sim.engine import scene_boxes
from llmdrone.sim.flight import Errors
from llmdrone.sim.presets import PRESETS
from llmdrone.sim.render import Renderer
from llmdrone.sim.world import PHYSICS_HZ, Block, World, magnet_params

FLIGHT_BLOCKS = 5
"""Blocks placed per take-off. The supply's 15 slots and the battery's 7 minutes both last."""
JPEG_QUALITY = 90
AT_REST_M_S = 0.001
KNOCKED_M = 0.002
"""A block counts as at rest once its centre moves slower than this."""


class QuietBus:
    """The two things the drone's flight code does on the bus: log and publish its events."""

    def log(self, level: str, text: str, **fields: object) -> None:
        pass

    def publish(self, topic: object, message: object) -> None:
        pass


# --- physics and camera --------------------------------------------------------------------------


def physics_rtf(seconds: float = 20.0) -> float:
    """Sim seconds per wall second, stepping a hovering drone that carries a block."""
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


def frame_rates(width: int, height: int, frames: int = 60, theirs_frames: int = 5) -> tuple[float, float]:
    """(ours, pybullet's) frames per second on one thread, JPEG included, each after one warm-up
    frame (ours builds its cached background in it)."""
    cv2.setNumThreads(1)
    layout = PadLayout()
    world = World(layout)
    camera = SimCamera.over(layout, width, height)
    renderer = Renderer(layout, camera)

    def ours() -> None:
        renderer.render_jpeg(scene_boxes(world), JPEG_QUALITY)

    def theirs() -> None:
        rgb = world.render(width, height, camera.view(), camera.projection())
        cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])

    try:
        return _rate(ours, frames), _rate(theirs, theirs_frames)
    finally:
        world.close()


def _rate(draw: Callable[[], None], frames: int) -> float:
    draw()
    start = time.perf_counter()
    for _ in range(frames):
        draw()
    return frames / (time.perf_counter() - start)


# --- connect cycles over CRTP/UDP ----------------------------------------------------------------


@dataclass
class ConnectTimes:
    cycle_s: list[float] = field(default_factory=list)
    """From open_link to close_link returning."""
    connect_s: list[float] = field(default_factory=list)
    """From open_link to fully_connected."""
    failed: Counter[str] = field(default_factory=Counter)


def connect_cycles(cycles: int = 100, timeout_s: float = 10.0) -> ConnectTimes:
    """Stock cflib against a sim Crazyflie on a free UDP port of 127.0.0.1."""
    import cflib.crtp

    cflib.crtp.init_drivers()
    world = World(PadLayout())
    firmware = Crazyflie(world.drones[0].vehicle, magnet_params(world.drones[0]))
    link = UdpLink("127.0.0.1", 0, firmware.handle, firmware.tick, firmware.on_air)
    stop = threading.Event()
    stepper = threading.Thread(target=_step_in_real_time, args=(world, stop), name="sim", daemon=True)
    link.start()
    stepper.start()
    times = ConnectTimes()
    try:
        with tempfile.TemporaryDirectory(prefix="bench-cflib-cache-") as cache:
            for _ in range(cycles):
                _connect_once(link.uri, cache, timeout_s, times)
    finally:
        stop.set()
        stepper.join(timeout=2)
        link.stop()
        world.close()
    return times


def _step_in_real_time(world: World, stop: threading.Event) -> None:
    """The sim thread: the only one that touches the world once it runs."""
    start, steps = time.monotonic(), 0
    while not stop.is_set():
        due = min(int((time.monotonic() - start) * PHYSICS_HZ) - steps, PHYSICS_HZ // 4)
        for _ in range(max(due, 0)):
            world.step()
            steps += 1
        time.sleep(0.001)


def _connect_once(uri: str, cache: str, timeout_s: float, times: ConnectTimes) -> None:
    start = time.perf_counter()
    cf, why = open_link(uri, Path(cache), timeout_s, timeout_s)
    connect_s = time.perf_counter() - start
    if cf is None:
        times.failed[why] += 1
        return
    stop_pings(cf)
    cf.close_link()
    times.cycle_s.append(time.perf_counter() - start)
    times.connect_s.append(connect_s)


# --- placements ----------------------------------------------------------------------------------


@dataclass
class Tally:
    """What the placements of one preset came to."""

    preset: str
    placed: int = 0
    """Actions the drone reported done."""
    failed: Counter[str] = field(default_factory=Counter)
    """Actions it reported failed, by the first words of the error."""
    misplaced: int = 0
    knocked: int = 0
    """Placed actions that moved a block already on the pad by more than KNOCKED_M."""
    cycles_s: list[float] = field(default_factory=list)
    """Sim seconds of each placement that began in the air (take-offs left out)."""
    errors_mm: list[float] = field(default_factory=list)
    """How far each placed block's centre rests from its cell's centre."""

    @property
    def tried(self) -> int:
        return self.placed + self.failed.total()

    @property
    def rate(self) -> float:
        return self.misplaced / self.placed if self.placed else float("nan")


def spaced_flight(layout: PadLayout, flight: int) -> list[m.Cell]:
    """Every other cell in x and in y, FLIGHT_BLOCKS a flight: blocks that land inside their
    cells never touch."""
    cells = [(x, y) for y in range(0, layout.cells, 2) for x in range(0, layout.cells, 2)]
    start = flight * FLIGHT_BLOCKS % len(cells)
    return (cells * 2)[start : start + FLIGHT_BLOCKS]


TOUCHING_PATCH = ((0, 0), (1, 0), (2, 0), (0, 1), (1, 1))
"""A flight's blocks when they touch, in the order flown: a row of three, then two on it, the
last lowered into the corner of two placed neighbours."""


def touching_flight(layout: PadLayout, flight: int) -> list[m.Cell]:
    """TOUCHING_PATCH, moved to another part of the pad each flight."""
    corners = [(x, y) for y in range(0, layout.cells - 1, 3) for x in range(0, layout.cells - 2, 3)]
    ox, oy = corners[flight % len(corners)]
    return [(ox + x, oy + y) for x, y in TOUCHING_PATCH]


FLIGHTS = {"spaced": spaced_flight, "touching": touching_flight}


def placements(
    preset: str, count: int, profile: str, seed: int, cells: str = "spaced", perfect_estimate: bool = False
) -> Tally:
    tally = Tally(preset)
    layout = PadLayout()
    errors = PRESETS[preset]
    if perfect_estimate:
        errors = replace(errors, estimate_bias_m=0.0, estimate_noise_m=0.0)
    with tempfile.TemporaryDirectory(prefix="bench-sim-") as tmp:
        record = FlightRecord(Path(tmp) / "drone.sqlite")
        flight = 0
        while tally.tried < count:
            targets = FLIGHTS[cells](layout, flight)[: count - tally.tried]
            _fly_once(layout, errors, seed * 1000 + flight, record, PROFILES[profile], targets, tally)
            flight += 1
    return tally


def _fly_once(
    layout: PadLayout,
    errors: Errors,
    seed: int,
    record: FlightRecord,
    profile: FlightProfile,
    targets: list[m.Cell],
    tally: Tally,
) -> None:
    """One take-off in a fresh world, a block to each target, and a landing. A failed action
    leaves the drone in a state the bench does not judge, so the flight ends there."""
    world = World(layout, errors=errors, seed=seed)
    try:
        drone = Drone(cast(Bus, QuietBus()), DirectLink(world, world.drones[0]), layout, record, profile)
        drone.refill(m.SupplyRefill())
        for cell in targets:
            if not _place_one(world, drone, cell, f"flight{seed}", tally):
                return
        drone.shutdown()
    finally:
        world.close()


def _place_one(world: World, drone: Drone, cell: m.Cell, build: str, tally: Tally) -> bool:
    layout = world.layout
    x, y = layout.cell_centre_m(cell)
    waiting = {b.body for b in world.blocks if b.slot is not None}
    resting = {b.body: world.position(b) for b in world.blocks if b.on_magnet and b.held_by is None}
    in_air = world.drones[0].vehicle.airborne
    before = world.t_s
    result = drone.place(m.DroneTarget(build_id=build, action_id=tally.tried, drop_m=(x, y, 0.0)))
    if not result.ok:
        tally.failed[" ".join(result.error.split()[:6])] += 1
        return False
    if in_air:
        tally.cycles_s.append(world.t_s - before)
    landed = _landed(world, _let_go(world, waiting))
    tally.placed += 1
    tally.errors_mm.append(1000 * float(np.hypot(landed[0] - x, landed[1] - y)))
    tally.misplaced += layout.cell_at(*landed) != cell
    tally.knocked += any(
        np.linalg.norm(world.position(b) - resting[b.body]) > KNOCKED_M
        for b in world.blocks
        if b.body in resting
    )
    return True


def _let_go(world: World, waiting: set[int]) -> Block:
    """The block that waited in the supply before this action and is held by nobody now."""
    gone = [b for b in world.blocks if b.body in waiting and b.slot is None and b.held_by is None]
    assert len(gone) == 1, f"one block should have left the supply, not {len(gone)}"
    return gone[0]


def _landed(world: World, block: Block, max_s: float = 3.0) -> tuple[float, float]:
    """Where a block comes to rest: step (the drone hovering clear) until it stops moving."""
    for _ in range(round(max_s * PHYSICS_HZ)):
        world.step()
        velocity, _ = p.getBaseVelocity(block.body, physicsClientId=world.client)
        if np.linalg.norm(velocity) < AT_REST_M_S:
            break
    x, y, _ = world.position(block)
    return float(x), float(y)


# --- report --------------------------------------------------------------------------------------


def _run_preset(job: tuple[str, int, str, int, str, bool]) -> tuple[Tally, float]:
    start = time.perf_counter()
    tally = placements(*job)
    return tally, time.perf_counter() - start


def _percentiles(values: list[float], *q: float) -> list[float]:
    return [float(v) for v in np.percentile(values, q)] if values else [float("nan")] * len(q)


def _print_speed(connects: int) -> None:
    print(f"{'physics real-time factor, no rendering':40} {physics_rtf():7.1f}x")
    for width, height in ((640, 480), (1280, 720)):
        ours, theirs = frame_rates(width, height)
        label = f"camera {width}x{height}, JPEG, 1 thread"
        print(f"{label:40} {ours:7.0f} fps   pybullet {theirs:5.1f} fps   ratio {ours / theirs:.0f}x")
    if connects > 0:
        _print_connects(connect_cycles(connects))


def _print_connects(times: ConnectTimes) -> None:
    rows = (("open_link to close_link", times.cycle_s), ("  of which to fully_connected", times.connect_s))
    print(f"cflib connect cycles over UDP: {len(times.cycle_s)}, {times.failed.total()} failed")
    for label, seconds in rows:
        p50, p95 = _percentiles(seconds, 50, 95)
        first = seconds[0] if seconds else float("nan")
        worst = max(seconds, default=float("nan"))
        print(
            f"  {label:38} median {p50:.3f} s  p95 {p95:.3f} s  max {worst:.3f} s  first (cold) {first:.3f} s"
        )
    for why, n in times.failed.items():
        print(f"    {n} x {why}")


def _print_tally(tally: Tally, wall_s: float) -> None:
    p50, p90 = _percentiles(tally.errors_mm, 50, 90)
    cycle = statistics.mean(tally.cycles_s) if tally.cycles_s else float("nan")
    misplaced = f"{tally.misplaced}/{tally.placed}"
    print(
        f"{tally.preset:7} {tally.tried:5} {tally.failed.total():6}  {misplaced:>9} {tally.rate:6.1%}"
        f"  {tally.knocked:7}  {cycle:7.1f}  {p50:6.1f} {p90:6.1f}  {wall_s:6.0f}"
    )
    for why, n in tally.failed.items():
        print(f"        {n} failed: {why} ...")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--placements", type=int, default=100, help="placements per preset (default 100)")
    parser.add_argument(
        "--profile", default="paper", choices=sorted(PROFILES), help="flight profile (default paper)"
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of the presets' errors (default 1)")
    parser.add_argument(
        "--connects", type=int, default=100, help="cflib connect cycles (default 100; 0: none)"
    )
    parser.add_argument(
        "--presets",
        nargs="*",
        default=list(PRESETS),
        choices=list(PRESETS),
        metavar="PRESET",
        help="(default all)",
    )
    parser.add_argument(
        "--cells",
        choices=sorted(FLIGHTS),
        default="touching",
        help="spaced: every other cell, no block beside another; touching: blocks side by side, as "
        "designs put them (default)",
    )
    parser.add_argument(
        "--perfect-estimate",
        action="store_true",
        help="the presets' draughts without their estimate errors: the ceiling of a camera correction",
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="presets flown at once")
    args = parser.parse_args()

    start = time.perf_counter()
    _print_speed(args.connects)
    print(
        f"\n{args.profile} profile, seed {args.seed}, {args.cells} cells, "
        f"{FLIGHT_BLOCKS} blocks per take-off{', perfect estimate' if args.perfect_estimate else ''}\n"
        "preset   tried failed  misplaced   rate  knocked  cycle s  error mm p50/p90  wall s"
    )
    jobs = [
        (preset, args.placements, args.profile, args.seed, args.cells, args.perfect_estimate)
        for preset in args.presets
    ]
    # The timings above ran alone; the placements count sim seconds, so they may share the CPUs.
    with ProcessPoolExecutor(max_workers=max(1, min(args.jobs, len(jobs)))) as pool:
        for tally, wall_s in pool.map(_run_preset, jobs):
            _print_tally(tally, wall_s)
    print(f"\nwhole bench: {time.perf_counter() - start:.0f} s wall")


if __name__ == "__main__":
    main()
