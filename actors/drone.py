"""The drone actor: picks a block from the supply and drops it at a world point.

The vehicle sits behind DroneLink, so the same pickup and drop-off run against the sim over Zenoh
or, later, a Crazyflie over cflib. The drone side keeps its own safety: it refuses any target
outside the flight volume, whoever asks, and flies each action key once (FlightRecord).
"""

from __future__ import annotations

import argparse
import sqlite3
import threading
import time
from pathlib import Path
from typing import Literal, Protocol

import msgspec

from llmdrone.actors.registry import add_grid_argument
from llmdrone.actors.runtime import Actor, Bus, QueryError, state_dir
from llmdrone.errors import LlmDroneError
from llmdrone.schemas import codec, keys
from llmdrone.schemas.messages import (
    DroneCommand,
    DroneCommandResult,
    DroneEvent,
    DroneTarget,
    PlaceResult,
    Vec3,
)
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
    def holding(self) -> bool:
        """Whether the vehicle holds a block now."""
        ...


class SimLink:
    """Flies the sim's drone through queries on the sim's drone command key."""

    def __init__(self, actor: Bus) -> None:
        self.actor = actor

    def goto(self, position_m: Vec3, speed_m_s: float) -> Vec3:
        return self._send(DroneCommand(kind="goto", position_m=position_m, speed_m_s=speed_m_s)).position_m

    def grab(self) -> None:
        self._send(DroneCommand(kind="grab"))

    def release(self) -> None:
        self._send(DroneCommand(kind="release"))

    def holding(self) -> bool:
        return self._send(DroneCommand(kind="status")).holding

    def _send(self, command: DroneCommand) -> DroneCommandResult:
        try:
            result: DroneCommandResult = self.actor.query(
                keys.SIM_DRONE_COMMAND, command, timeout_s=LEG_TIMEOUT_S
            )
        except QueryError as exc:
            raise LinkError(str(exc)) from exc
        if not result.ok:
            raise LinkError(f"{command.kind} failed: {result.error}")
        return result


class FlightRecord:
    """What the drone did for each action key, in SQLite, so that a restarted drone actor answers
    a repeated command from the record instead of flying it twice. A flight goes flying, then
    releasing just before the block is let go, then done."""

    def __init__(self, path: Path) -> None:
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("CREATE TABLE IF NOT EXISTS flights (key TEXT PRIMARY KEY, state TEXT, result BLOB)")
        self._lock = threading.Lock()

    def state(self, key: str) -> tuple[str, PlaceResult | None]:
        with self._lock:
            row = self._db.execute("SELECT state, result FROM flights WHERE key = ?", (key,)).fetchone()
        if row is None:
            return "", None
        return row[0], codec.decode(row[1], PlaceResult) if row[1] else None

    def mark(self, key: str, state: str, result: PlaceResult | None = None) -> None:
        blob = codec.encode(result) if result is not None else None
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO flights VALUES (?, ?, ?)", (key, state, blob))

    def unfinished(self) -> list[tuple[str, str]]:
        with self._lock:
            return self._db.execute(
                "SELECT key, state FROM flights WHERE state IN ('flying', 'releasing')"
            ).fetchall()


class Drone:
    def __init__(self, actor: Bus, link: DroneLink, layout: PadLayout, record: FlightRecord) -> None:
        self.actor = actor
        self.link = link
        self.layout = layout
        self.record = record

    def recover(self) -> None:
        """After a restart: finish what the record says was under way, and bring the vehicle to a
        safe state. A block still held goes back to the supply, and its action may be flown again;
        a block that was being let go and is no longer held counts as placed."""
        holding = self.link.holding()
        for key, state in self.record.unfinished():
            if state == "releasing" and not holding:
                build_id, _, action = key.rpartition("/")
                self.record.mark(key, "done", PlaceResult(build_id=build_id, action_id=int(action), ok=True))
                self.actor.log(
                    "warning",
                    f"action {key} was being released when the drone actor stopped; counted as placed",
                )
            else:
                self.record.mark(key, "aborted")
                self.actor.log(
                    "warning",
                    f"action {key} was cut short when the drone actor stopped; it can be flown again",
                )
        if holding:
            sx, sy, _ = self.layout.supply_position_m()
            self.actor.log("warning", "the vehicle holds a block: returning it to the supply")
            self.link.goto((sx, sy, CRUISE_Z_M), CRUISE_SPEED_M_S)
            self.link.goto((sx, sy, self._grab_z() + self.layout.block_m), APPROACH_SPEED_M_S)
            self.link.release()
            self.link.goto((sx, sy, CRUISE_Z_M), APPROACH_SPEED_M_S)

    def place(self, target: DroneTarget) -> PlaceResult:
        key = f"{target.build_id}/{target.action_id}"
        state, recorded = self.record.state(key)
        if state == "done" and recorded is not None:
            self.actor.log("info", f"action {key} was flown already; answering from the record")
            return msgspec.structs.replace(recorded, from_record=True)
        if not self.layout.in_flight_volume(target.drop_m):
            low, high = self.layout.flight_volume_m()
            return self._refuse(
                target,
                f"the target {_fmt(target.drop_m)} is outside the flight volume {_fmt(low)} to {_fmt(high)}",
            )
        self.record.mark(key, "flying")
        try:
            self._fly(target, key)
        except LinkError as exc:
            self.record.mark(key, "failed")
            return self._refuse(target, str(exc))
        result = PlaceResult(build_id=target.build_id, action_id=target.action_id, ok=True)
        self.record.mark(key, "done", result)
        return result

    def _refuse(self, target: DroneTarget, error: str) -> PlaceResult:
        self.actor.log("error", f"action {target.action_id} failed: {error}")
        return PlaceResult(build_id=target.build_id, action_id=target.action_id, ok=False, error=error)

    def _grab_z(self) -> float:
        return self.layout.block_m + DRONE_BODY_M[2] / 2 + 0.005

    def _fly(self, target: DroneTarget, key: str) -> None:
        sx, sy, _ = self.layout.supply_position_m()
        block = self.layout.block_m
        above_supply = (sx, sy, CRUISE_Z_M)
        self.link.goto(above_supply, CRUISE_SPEED_M_S)
        self.link.goto((sx, sy, self._grab_z()), APPROACH_SPEED_M_S)
        self.link.grab()
        self.link.goto(above_supply, APPROACH_SPEED_M_S)
        self._event(target, "picked", above_supply)

        x, y, z = target.drop_m
        self.link.goto((x, y, CRUISE_Z_M), CRUISE_SPEED_M_S)
        drop_at = (x, y, z + block + DRONE_BODY_M[2] / 2 + DROP_CLEARANCE_M)
        self.link.goto(drop_at, APPROACH_SPEED_M_S)
        self.record.mark(key, "releasing")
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


def _fmt(point: Vec3) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in point) + ") m"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    parser.add_argument(
        "--link", choices=["sim"], default="sim", help="how to reach the vehicle (default sim)"
    )


def run(actor: Actor, args: argparse.Namespace) -> None:
    record = FlightRecord(state_dir(actor.site) / "drone.sqlite")
    drone = Drone(actor, SimLink(actor), PadLayout(cells=args.grid), record)
    try:
        drone.recover()
    except LinkError as exc:
        actor.log("error", f"cannot reach the vehicle to check its state: {exc}")
    actor.serve(keys.DRONE_PLACE, drone.place)
    actor.log("info", f"drone ready on the {args.link} link")
    actor.run_until_stopped()
