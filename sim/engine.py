"""The sim's main loop: steps physics in real time, serves each simulated Crazyflie over CRTP/UDP,
renders the camera, and publishes ground truth on the sim's own key."""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import dataclass

import numpy as np

from llmdrone.actors.runtime import Actor
from llmdrone.schemas import keys
from llmdrone.schemas.messages import Frame, SimTruth, SupplyRefill, SupplyState
from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout, PadPlacement
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.crazyflie import Crazyflie
from llmdrone.sim.crtp import LINKS, UdpLink
from llmdrone.sim.models import MODELS
from llmdrone.sim.presets import PRESETS
from llmdrone.sim.render import Box, Renderer, RenderOptions
from llmdrone.sim.world import PHYSICS_HZ, Drone, Faults, World, magnet_params

CAMERA_NAME = "sim"
TRUTH_HZ = 5.0
BLOCK_RGB = (217, 31, 26)
DRONE_RGB = (38, 38, 46)
TETHER_RGB = (90, 90, 90)


@dataclass
class View:
    """One of the sim's cameras, with its renderer and frame rate."""

    name: str
    camera: SimCamera
    renderer: Renderer
    fps: float
    seq: int = 0
    next_frame_s: float = 0.0


class Sim:
    def __init__(self, actor: Actor, args: argparse.Namespace, layout: PadLayout) -> None:
        self.actor = actor
        self.args = args
        self.layout = layout
        pad_pose: PadPlacement = getattr(args, "pad_pose", PadPlacement())
        faults = Faults(
            misplace_block=args.misplace,
            misplace_by_m=tuple(v * layout.cell_m for v in (args.misplace_by or (0, 1))),  # type: ignore[arg-type]
            miss_pickup=args.miss_pickup,
        )
        self.world = World(
            layout,
            drones=args.drones,
            errors=PRESETS[args.preset],
            seed=args.seed,
            magnet=args.magnet,
            faults=faults,
            battery_charge=args.battery,
            battery_ah=args.battery_mah / 1000 if args.battery_mah else None,
            pad_pose=pad_pose,
            battery_swap_s=args.battery_swap,
            model=MODELS[args.vehicle],
        )
        for drone in self.world.drones:
            drone.vehicle.lighthouse_lost_from_s = args.lose_lighthouse
        options = RenderOptions(
            noise_sigma=args.noise, blur_sigma_px=args.blur, ambient=args.light, seed=args.seed
        )
        cameras = [(CAMERA_NAME, SimCamera.over(layout, args.width, args.height), args.fps)]
        if getattr(args, "oblique", None):
            azimuth, elevation = args.oblique
            oblique = SimCamera.oblique(layout, azimuth, elevation, args.width, args.height)
            cameras.append((keys.SIM_OBLIQUE_CAMERA, oblique, args.oblique_fps))
        self.views = [
            View(name, camera, Renderer(layout, camera, options, pad_pose=pad_pose), fps)
            for name, camera, fps in cameras
            if fps > 0
        ]
        self.links = [self._serve(i, drone) for i, drone in enumerate(self.world.drones)]
        self._refills = 0
        """Refills asked for by the queryable's thread, done by the sim's."""

    def _serve(self, index: int, drone: Drone) -> UdpLink:
        firmware = Crazyflie(drone.vehicle, magnet_params(drone))
        port = self.args.crtp_port + index
        return UdpLink(
            self.args.crtp_host,
            port,
            firmware.handle,
            firmware.tick,
            firmware.on_air,
            firmware.bootloader,
            link=LINKS[self.args.link],
            seed=self.args.seed * 1000 + index,
        )

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="sim", daemon=True)
        self._thread.start()

    def join(self, timeout_s: float = 5.0) -> None:
        self._thread.join(timeout_s)

    def _run(self) -> None:
        """The sim thread: pybullet stays on it, from the world's creation to its end."""
        for link in self.links:
            link.start()
        self.actor.serve(keys.SIM_REFILL, self._refill_request)
        uris = ", ".join(link.uri for link in self.links)
        n = self.layout.cells
        self.actor.log(
            "info",
            f"sim ready: {n}x{n} pad, {self.layout.supply_slots} blocks in the supply, "
            f"preset {self.args.preset}, {MODELS[self.args.vehicle].device_type_name} on {uris} "
            f"({self.args.link} link)",
        )
        try:
            self._loop()
        except Exception as exc:
            # The world is gone: stop the actor so that its supervisor restarts a fresh one.
            self.actor.log("error", f"the sim loop failed: {exc!r}")
            self.actor.stop()
        finally:
            for link in self.links:
                link.stop()
            self.world.close()

    def _loop(self) -> None:
        world, speed = self.world, self.args.speed
        steps = 0
        start = time.monotonic()
        next_truth = 0.0
        boots = [drone.vehicle.boots for drone in world.drones]
        while not self.actor.stopping:
            now = time.monotonic() - start
            due = min(int(now * speed * PHYSICS_HZ) - steps, PHYSICS_HZ // 4)
            for _ in range(max(due, 0)):
                steps += 1
                world.step()
            for i, drone in enumerate(world.drones):
                if drone.vehicle.boots != boots[i]:
                    boots[i] = drone.vehicle.boots
                    self.actor.log("info", f"the operator put a fresh battery in drone {i}; it reboots")
            if self._refills:
                added = world.refill()
                self._refills = 0
                self.actor.log("info", f"supply refilled: {added} blocks added")
            for view in self.views:
                if now >= view.next_frame_s:
                    view.next_frame_s = max(view.next_frame_s + 1 / view.fps, now - 0.1)
                    view.seq += 1
                    self._publish_frame(view)
            if now >= next_truth:
                next_truth = now + 1 / TRUTH_HZ
                self._publish_truth()
            time.sleep(0.001)

    def _refill_request(self, request: SupplyRefill) -> SupplyState:
        # The queryable runs on another thread; the refill itself happens on the sim's.
        self._refills += 1
        deadline = time.monotonic() + 5
        while self._refills and time.monotonic() < deadline:
            time.sleep(0.01)
        slots = self.layout.supply_slots
        return SupplyState(slots=slots, next_slot=0, left=self.world.supply_left())

    def _publish_frame(self, view: View) -> None:
        cam = view.camera
        jpeg = view.renderer.render_jpeg(scene_boxes(self.world), self.args.jpeg_quality)
        stamp = time.time_ns()
        self.actor.publish(
            keys.CAMERA_FRAME,
            Frame(
                stamp_ns=stamp,
                camera=view.name,
                seq=view.seq,
                format="jpeg",
                width_px=cam.width_px,
                height_px=cam.height_px,
                data=memoryview(jpeg),
            ),
        )
        if (view.seq - 1) % max(1, round(view.fps)) == 0:
            self.actor.publish(keys.CAMERA_INFO, cam.info(stamp, view.name))

    def _publish_truth(self) -> None:
        world = self.world
        truth = world.truth()
        self.actor.publish(
            keys.SIM_TRUTH,
            SimTruth(
                stamp_ns=time.time_ns(),
                blocks_on_pad=sorted(t.cell for t in truth if t.cell is not None),
                drone_m=world.drone_m,
                carrying=world.drones[0].held is not None,
                blocks=truth,
                drones_m=[d.position_m for d in world.drones],
                supply_left=world.supply_left(),
            ),
        )


def scene_boxes(world: World) -> list[Box]:
    """The scene as the renderer draws it: every block, each drone, and its tether."""
    b = world.layout.block_m
    out = [Box(t.position_m, t.orientation_xyzw, (b, b, b), BLOCK_RGB) for t in world.truth()]
    for drone in world.drones:
        anchor = drone.anchor_m
        end = anchor - np.array([0.0, 0.0, world.layout.tether_m])
        if drone.held is not None:
            end = world.position(drone.held) + np.array([0.0, 0.0, b / 2])
        out.append(Box(drone.body_m, (0.0, 0.0, 0.0, 1.0), DRONE_BODY_M, DRONE_RGB))
        start = (float(anchor[0]), float(anchor[1]), float(anchor[2]))
        out.append(Box.between(start, (float(end[0]), float(end[1]), float(end[2])), 0.002, TETHER_RGB))
    return out
