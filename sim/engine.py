"""The sim's main loop: steps physics in real time, renders the camera, and runs drone commands."""

from __future__ import annotations

import argparse
import queue
import random
import threading
import time
from dataclasses import dataclass, field

import cv2

from llmdrone.actors.runtime import Actor
from llmdrone.schemas import keys
from llmdrone.schemas.messages import Cell, DroneCommand, DroneCommandResult, Frame, SimTruth, Vec3
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.world import PHYSICS_HZ, World

CAMERA_NAME = "sim"


@dataclass
class Misplacement:
    """Shifts the drone's flight while it carries the Nth block, as a positioning error would."""

    block_number: int
    layout: PadLayout
    offset: Cell | None = None
    rng: random.Random = field(default_factory=random.Random)

    def drift_m(self, grabs: int, goto_m: Vec3) -> tuple[float, float] | None:
        if grabs != self.block_number:
            return None
        cell = self.layout.cell_at(goto_m[0], goto_m[1])
        if cell is None:
            return None
        if self.offset is None:
            options = [
                (dx, dy)
                for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if self.layout.contains((cell[0] + dx, cell[1] + dy))
            ]
            if not options:
                return None
            self.offset = self.rng.choice(options)
        return self.offset[0] * self.layout.cell_m, self.offset[1] * self.layout.cell_m


@dataclass
class _Pending:
    command: DroneCommand
    done: threading.Event = field(default_factory=threading.Event)
    result: DroneCommandResult | None = None


class Sim:
    def __init__(self, actor: Actor, args: argparse.Namespace) -> None:
        self.actor = actor
        self.layout = PadLayout(cells=args.grid)
        self.camera = SimCamera.over(self.layout, args.width, args.height)
        self.fps = args.fps
        self.speed = args.speed
        self.misplacement = (
            Misplacement(args.misplace, self.layout, args.misplace_by, random.Random(args.seed))
            if args.misplace > 0
            else None
        )
        self._commands: queue.Queue[_Pending] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="sim", daemon=True)

    def start(self) -> None:
        self.actor.serve(keys.SIM_DRONE_COMMAND, self.command)
        self._thread.start()

    def command(self, command: DroneCommand) -> DroneCommandResult:
        """Queryable handler: hand the command to the sim thread and wait until it is done."""
        if command.kind == "goto" and not command.speed_m_s > 0:
            return DroneCommandResult(ok=False, position_m=(0.0, 0.0, 0.0), error="speed_m_s must be above 0")
        if command.kind == "goto" and not self.layout.in_flight_volume(command.position_m):
            # The vehicle's own geofence: no setpoint outside the volume, whoever sends it.
            low, high = self.layout.flight_volume_m()
            return DroneCommandResult(
                ok=False,
                position_m=(0.0, 0.0, 0.0),
                error=f"goto {command.position_m} is outside the flight volume {low} to {high}",
            )
        pending = _Pending(command)
        self._commands.put(pending)
        while not pending.done.wait(0.1):
            if self.actor.stopping or not self._thread.is_alive():
                raise RuntimeError("the sim is stopping")
        assert pending.result is not None
        return pending.result

    # --- the sim thread --------------------------------------------------------------------------

    def _run(self) -> None:
        world = World(self.layout)
        self.actor.log("info", f"sim ready: {self.layout.cells}x{self.layout.cells} pad")
        goto: _Pending | None = None
        goto_target: Vec3 = world.drone_m
        drift: tuple[float, float] | None = None
        grabs = 0
        steps = 0
        seq = 0
        start = time.monotonic()
        next_frame = next_truth = 0.0
        try:
            while not self.actor.stopping:
                now = time.monotonic() - start
                due = min(int(now * self.speed * PHYSICS_HZ) - steps, PHYSICS_HZ // 4)
                for _ in range(max(due, 0)):
                    steps += 1
                    if goto is not None:
                        step_m = goto.command.speed_m_s / PHYSICS_HZ
                        if world.move_drone_towards(goto_target, step_m):
                            goto.result = DroneCommandResult(ok=True, position_m=world.drone_m)
                            goto.done.set()
                            goto = None
                    world.step()
                while goto is None:
                    try:
                        pending = self._commands.get_nowait()
                    except queue.Empty:
                        break
                    kind = pending.command.kind
                    if kind == "goto":
                        goto, goto_target = pending, pending.command.position_m
                        if world.held is not None and self.misplacement is not None:
                            drift = drift or self.misplacement.drift_m(grabs, goto_target)
                        if drift is not None:
                            x, y, z = goto_target
                            goto_target = (x + drift[0], y + drift[1], z)
                        continue
                    actions = {"grab": world.grab, "release": world.release, "status": lambda: ""}
                    error = actions[kind]()
                    if kind == "grab" and not error:
                        grabs += 1
                    if kind == "release" and not error and drift is not None:
                        self.actor.log("warning", f"misplaced block {grabs} by {drift} m on purpose")
                        drift = None
                    pending.result = DroneCommandResult(
                        ok=not error, position_m=world.drone_m, error=error, holding=world.held is not None
                    )
                    pending.done.set()
                if now >= next_frame:
                    next_frame = now + 1 / self.fps
                    seq += 1
                    self._publish_frame(world, seq)
                if now >= next_truth:
                    next_truth = now + 0.5
                    self._publish_truth(world)
                time.sleep(0.002)
        except Exception as exc:
            # The world is gone: stop the actor so that its supervisor restarts a fresh one.
            self.actor.log("error", f"the sim loop failed: {exc!r}")
            self.actor.stop()
        finally:
            world.close()

    def _publish_frame(self, world: World, seq: int) -> None:
        cam = self.camera
        rgb = world.render(cam.width_px, cam.height_px, cam.view(), cam.projection())
        ok, jpeg = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
        if not ok:
            raise RuntimeError("OpenCV failed to encode a frame")
        stamp = time.time_ns()
        self.actor.publish(
            keys.CAMERA_FRAME,
            Frame(
                stamp_ns=stamp,
                camera=CAMERA_NAME,
                seq=seq,
                format="jpeg",
                width_px=cam.width_px,
                height_px=cam.height_px,
                data=memoryview(jpeg.tobytes()),
            ),
        )
        if (seq - 1) % max(1, round(self.fps)) == 0:
            self.actor.publish(keys.CAMERA_INFO, cam.info(stamp, CAMERA_NAME))

    def _publish_truth(self, world: World) -> None:
        self.actor.publish(
            keys.SIM_TRUTH,
            SimTruth(
                stamp_ns=time.time_ns(),
                blocks_on_pad=world.block_cells(),
                drone_m=world.drone_m,
                carrying=world.held is not None,
            ),
        )
