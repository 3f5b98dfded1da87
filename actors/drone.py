"""The drone actor: picks a block from the supply and drops it at a world point.

The vehicle sits behind DroneLink, so the same pickup and drop-off run against the sim over Zenoh
or, later, a Crazyflie over cflib.
"""

from __future__ import annotations

import argparse
import time
from typing import Literal, Protocol

from llmdrone.actors.registry import add_grid_argument
from llmdrone.actors.runtime import Actor, Bus, QueryError
from llmdrone.errors import LlmDroneError
from llmdrone.schemas import keys
from llmdrone.schemas.messages import DroneCommand, DroneEvent, DroneTarget, PlaceResult, Vec3
from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout

CRUISE_Z_M = 0.3
"""Height for flying between supply and pad, above any block."""
CRUISE_SPEED_M_S = 0.6
APPROACH_SPEED_M_S = 0.25
DROP_CLEARANCE_M = 0.012
"""How far above the pad the bottom of a held block is let go."""
LEG_TIMEOUT_S = 30.0


class LinkError(LlmDroneError):
    """The vehicle did not do what it was told."""


class DroneLink(Protocol):
    def goto(self, position_m: Vec3, speed_m_s: float) -> Vec3: ...
    def grab(self) -> None: ...
    def release(self) -> None: ...


class SimLink:
    """Flies the sim's drone through queries on the sim's drone command key."""

    def __init__(self, actor: Bus) -> None:
        self.actor = actor

    def goto(self, position_m: Vec3, speed_m_s: float) -> Vec3:
        return self._send(DroneCommand(kind="goto", position_m=position_m, speed_m_s=speed_m_s))

    def grab(self) -> None:
        self._send(DroneCommand(kind="grab"))

    def release(self) -> None:
        self._send(DroneCommand(kind="release"))

    def _send(self, command: DroneCommand) -> Vec3:
        try:
            result = self.actor.query(keys.SIM_DRONE_COMMAND, command, timeout_s=LEG_TIMEOUT_S)
        except QueryError as exc:
            raise LinkError(str(exc)) from exc
        if not result.ok:
            raise LinkError(f"{command.kind} failed: {result.error}")
        return result.position_m


class Drone:
    def __init__(self, actor: Bus, link: DroneLink, layout: PadLayout) -> None:
        self.actor = actor
        self.link = link
        self.layout = layout

    def place(self, target: DroneTarget) -> PlaceResult:
        try:
            self._fly(target)
        except LinkError as exc:
            self.actor.log("error", f"action {target.action_id} failed: {exc}")
            return PlaceResult(build_id=target.build_id, action_id=target.action_id, ok=False, error=str(exc))
        return PlaceResult(build_id=target.build_id, action_id=target.action_id, ok=True)

    def _fly(self, target: DroneTarget) -> None:
        sx, sy, _ = self.layout.supply_position_m()
        block = self.layout.block_m
        grab_z = block + DRONE_BODY_M[2] / 2 + 0.005
        above_supply = (sx, sy, CRUISE_Z_M)
        self.link.goto(above_supply, CRUISE_SPEED_M_S)
        self.link.goto((sx, sy, grab_z), APPROACH_SPEED_M_S)
        self.link.grab()
        self.link.goto(above_supply, APPROACH_SPEED_M_S)
        self._event(target, "picked", above_supply)

        x, y, z = target.drop_m
        self.link.goto((x, y, CRUISE_Z_M), CRUISE_SPEED_M_S)
        drop_at = (x, y, z + block + DRONE_BODY_M[2] / 2 + DROP_CLEARANCE_M)
        self.link.goto(drop_at, APPROACH_SPEED_M_S)
        self.link.release()
        self._event(target, "released", drop_at)
        self.link.goto((x, y, CRUISE_Z_M), APPROACH_SPEED_M_S)
        self.link.goto(above_supply, CRUISE_SPEED_M_S)
        self._event(target, "clear", above_supply)

    def _event(self, target: DroneTarget, phase: Literal["picked", "released", "clear"], at: Vec3) -> None:
        self.actor.publish(
            keys.DRONE_EVENT,
            DroneEvent(
                build_id=target.build_id,
                action_id=target.action_id,
                stamp_ns=time.time_ns(),
                phase=phase,
                position_m=at,
            ),
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    parser.add_argument(
        "--link", choices=["sim"], default="sim", help="how to reach the vehicle (default sim)"
    )


def run(actor: Actor, args: argparse.Namespace) -> None:
    drone = Drone(actor, SimLink(actor), PadLayout(cells=args.grid))
    actor.serve(keys.DRONE_PLACE, drone.place)
    actor.log("info", f"drone ready on the {args.link} link")
    actor.run_until_stopped()
