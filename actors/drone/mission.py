"""The drone's job: take the next block from the supply and leave it at a world point.

With passive magnets nothing is told to grab or release: the hanging magnet catches a block when
it comes down onto it, and the pad's stronger magnet takes the block when it is lowered onto the
pad. So the drone only flies, and checks what it carries by the thrust it needs to hover: a
block of 5 g on a 30 g drone takes about 17% more.

Safety is the drone's own, whoever asks: every setpoint inside the flight volume, nothing new on
a low battery, the vehicle armed before each take-off, a fault in flight (battery, positioning,
the fence) ended by landing, and each action key flown once (FlightRecord).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Literal

import msgspec

from llmdrone.actors.drone.link import (
    BatteryLow,
    BatteryRanLow,
    DroneLink,
    InFlightFault,
    LinkError,
    PreflightError,
    VehicleStopped,
)
from llmdrone.actors.drone.profile import FlightProfile
from llmdrone.actors.drone.record import FlightRecord
from llmdrone.actors.runtime import Bus
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas import keys
from llmdrone.schemas.messages import (
    DroneEvent,
    DroneTarget,
    Failure,
    PlaceResult,
    SupplyRefill,
    SupplyState,
    Vec3,
)
from llmdrone.schemas.pad import PadLayout

STOCK_THRUST_BASE = "stock thrust base"
"""The flight record's name for the vehicle's own posCtlPid.thrustBase, before the drone set it."""
REST_HEIGHT = "rest height"
"""The flight record's name for the last resting height measured."""
ON_THE_FLOOR_M = (-0.05, 0.15)
"""The heights a landed drone's estimate may read: anything else is not a drone on the floor."""
AIRBORNE_ABOVE_M = 0.02
"""The supervisor says "flying" for 2 s after the motors stop; a drone this close to its resting
height is on the floor, whatever the flag says."""
TRAY_SPOTS_M = (0.0, 0.015, -0.015)
"""Where in the tray, along y from its middle, the drone lowers a block, one try after another."""
LINK_LOST = "the link to the vehicle"
"""Every link failure's message starts so, for the person reading it."""


class FlightError(LlmDroneError):
    failure = Failure.FLIGHT_FAULT


class Geofenced(FlightError):
    failure = Failure.FENCED


class InTheWay(FlightError):
    """The block met something over its cell, and is in the tray now."""

    failure = Failure.IN_THE_WAY


class SupplyEmpty(FlightError):
    """Every slot of the supply is used: the operator refills it, and the drone goes on."""

    failure = Failure.SUPPLY


class NoBlockCaught(FlightError):
    failure = Failure.NO_BLOCK


class NotSettled(FlightError):
    failure = Failure.NOT_SETTLED


class Drone:
    def __init__(
        self,
        actor: Bus,
        link: DroneLink,
        layout: PadLayout,
        record: FlightRecord,
        profile: FlightProfile | None = None,
        magnet: Literal["passive", "switchable"] = "passive",
    ) -> None:
        self.actor = actor
        self.link = link
        self.layout = layout
        self.record = record
        self.profile = profile or FlightProfile()
        self.magnet = magnet
        self._lock = threading.RLock()
        self._empty_thrust: float | None = None
        self._stop_asked = False
        """An operator's emergency stop, until the next take-off: the action it stopped fails."""
        self._mass_kg = 0.0
        """The vehicle's mass, as its firmware holds it (ctrlMel.mass); read on connecting."""
        self._rest_m = record.recalled(REST_HEIGHT) or self.profile.rest_height_m
        link.fence = self._inside_fence
        self._hover_thrust = 0.0
        """The thrust to hover that the last hold check measured."""
        self._idle_since = time.monotonic()
        self._low_battery = ""
        """Why the drone waits on the ground for a fresh battery; empty when it has one."""

    # --- the actor's queries ---------------------------------------------------------------------

    def place(self, target: DroneTarget) -> PlaceResult:
        key = f"{target.build_id}/{target.action_id}"
        with self._lock:
            try:
                recorded = self._flown(key)
            except LinkError as exc:
                return self._refuse(target, _link_message(exc), exc.failure)
            except PreflightError as exc:
                return self._refuse(target, str(exc), exc.failure)
        if recorded is not None:
            self.actor.log("info", f"action {key} was flown already; answering from the record")
            return msgspec.structs.replace(recorded, from_record=True)
        if not self.layout.in_flight_volume(target.drop_m):
            return self._refuse(target, self._outside(target.drop_m), Failure.FENCED)
        if self._low_battery and not self._fresh_battery():
            return self._refuse(target, self._low_battery, Failure.BATTERY, quiet=True)
        if self.record.slots_used() >= self.layout.supply_slots:
            return self._refuse(target, self._empty_supply(), Failure.SUPPLY, quiet=True)
        with self._lock:
            self.record.mark(key, "flying")
            try:
                self._fly(target, key)
            except LinkError as exc:
                self.record.mark(key, "failed")
                return self._refuse(target, _link_message(exc), exc.failure)
            except BatteryLow as exc:
                self.record.mark(key, "failed")
                self._wait_for_battery(exc)
                return self._refuse(target, str(exc), exc.failure, quiet=True)
            except InFlightFault as exc:
                self.record.mark(key, "failed")
                ended = self._end_flight(exc)
                if isinstance(exc, BatteryRanLow):
                    self._wait_for_battery(BatteryLow.at(self.link.state().battery_v))
                if isinstance(exc, VehicleStopped) and not self._stop_asked:
                    # Not the operator's stop: the watchdog's, after the link dropped for a
                    # second. The vehicle is rebooted before its next take-off; the action may
                    # fly again.
                    error = f"{LINK_LOST} was lost for long enough that {exc}"
                    return self._refuse(target, error, Failure.LINK_LOST)
                return self._refuse(target, f"{exc}; {ended}", exc.failure)
            except (FlightError, PreflightError) as exc:
                self.record.mark(key, "failed")
                return self._refuse(target, str(exc), exc.failure)
            finally:
                self._idle_since = time.monotonic()
            result = PlaceResult(build_id=target.build_id, action_id=target.action_id, ok=True)
            self.record.mark(key, "done", result)
            self._land_if_battery_low()
            return result

    def _flown(self, key: str) -> PlaceResult | None:
        """The recorded answer to an action flown already. One whose drop-off a restart cut
        short is settled first, from what the vehicle holds."""
        state, recorded = self.record.state(key)
        if state == "releasing":
            self.ready()
            state, recorded = self.record.state(key)
        return recorded if state == "done" else None

    def emergency_stop(self) -> str:
        """Stop the motors now, whatever is being flown: not under the flight lock, which a
        flight holds. The supervisor locks the vehicle; the next take-off reboots it."""
        self._stop_asked = True
        self.link.emergency_stop()
        self.actor.log("warning", "emergency stop: the vehicle's motors are stopped, and it is locked")
        return (
            "the vehicle's motors are stopped; it is locked until the drone reboots it before its "
            "next take-off"
        )

    def refill(self, request: SupplyRefill) -> SupplyState:
        self.record.refill()
        self.actor.log("info", f"supply refilled: all {self.layout.supply_slots} slots hold a block")
        return self.supply()

    def supply(self) -> SupplyState:
        used = self.record.slots_used()
        slots = self.layout.supply_slots
        return SupplyState(slots=slots, next_slot=used, left=max(slots - used, 0))

    # --- after a restart, and when idle ----------------------------------------------------------

    def settle_record(self) -> None:
        """After a restart: an action cut short before its drop-off may be flown again. One cut
        short during its drop-off is settled by ready(), once the vehicle says whether it still
        holds the block."""
        for key, state in self.record.unfinished():
            if state == "flying":
                self.record.mark(key, "aborted")
                self.actor.log(
                    "warning",
                    f"action {key} was cut short when the drone actor stopped; it can be flown again",
                )

    def ready(self) -> None:
        """Connected, checked, and in a safe state. A vehicle found in the air (after a restart
        or a lost link) may hold a block: it leaves it in the tray, then lands at home."""
        with self._lock:
            if self.link.connected():
                return
            self.link.connect()
            self._empty_thrust = None
            self._mass_kg = self.link.get_param("ctrlMel.mass")
            self._set_thrust_base()
            held = False
            if self._airborne():
                self.actor.log(
                    "warning",
                    "the vehicle is in the air: leaving anything it holds in the tray, then landing",
                )
                held = self._leave_in_tray()
                self._land()
            self._settle_drop_offs(held)

    def _settle_drop_offs(self, held: bool) -> None:
        """A drop-off cut short by a restart counts as placed, unless the vehicle came back
        still holding its block: then the block is in the tray, and the action may fly again."""
        for key, state in self.record.unfinished():
            if state != "releasing":
                continue
            if held:
                self.record.mark(key, "aborted")
                self.actor.log(
                    "warning",
                    f"action {key} was cut short before the pad took its block, which is now in the "
                    "tray; it can be flown again",
                )
            else:
                build_id, _, action = key.rpartition("/")
                self.record.mark(key, "done", PlaceResult(build_id=build_id, action_id=int(action), ok=True))
                self.actor.log(
                    "warning",
                    f"action {key} was being released when the drone actor stopped, and the vehicle "
                    "holds no block; counted as placed",
                )

    def shutdown(self) -> None:
        """Land if flying, then let go of the link."""
        with self._lock:
            try:
                if self.link.connected() and self._airborne():
                    self._land()
            except (LinkError, InFlightFault) as exc:
                self.actor.log("warning", f"could not land before stopping: {exc}")
            self.link.close()

    def land_if_idle(self) -> None:
        """Called every so often: land at home after idle_land_s with nothing to fly."""
        if time.monotonic() - self._idle_since < self.profile.idle_land_s:
            return
        if not self._lock.acquire(blocking=False):
            return
        try:
            if self.link.connected() and self._airborne():
                self.actor.log("info", "idle: landing at home")
                self._land()
        except (LinkError, InFlightFault) as exc:
            self.actor.log("warning", f"could not land when idle: {exc}")
        finally:
            self._lock.release()

    # --- one action ------------------------------------------------------------------------------

    def _fly(self, target: DroneTarget, key: str) -> None:
        self.ready()
        p = self.profile
        if not self._airborne() and self._takeoff():
            # It was stopped in flight and dropped to the floor, maybe with a block on its magnet.
            self._leave_in_tray()
        slot = self._pick_from_supply()
        above_slot = self._above(self.layout.supply_slot_m(slot))
        self._event(target, "picked", above_slot)

        x, y, z = target.drop_m
        drop_z = z + self.layout.block_m + self.layout.tether_m + p.drop_clearance_m
        self.record.mark(key, "releasing")
        self._drop((x, y, drop_z), target)
        self._event(target, "released", (x, y, drop_z))
        clear = self._above(self.layout.home_m)
        self._fly_to(clear)
        self._event(target, "clear", clear)

    def _drop(self, point: Vec3, target: DroneTarget) -> None:
        """Lower the block onto its cell until the pad's magnet takes it. A block that comes down
        on a neighbour's edge stays on the drone: it is tried again, a bounded number of times."""
        p = self.profile
        x, y, _ = point
        # The block hangs as it was caught, square to the supply (the world's axes); a square
        # block fits its cell at any quarter turn, so the drone turns it the least way.
        yaw = math.remainder(target.drop_yaw_deg, 90.0)
        for attempt in range(1, p.drop_tries + 1):
            # Hover over the cell until the block stops swinging: let go while it swings, and it
            # lands ahead of the drone, where the swing carried it.
            try:
                self._arrive((x, y, p.cruise_z_m), f"the cell at {_fmt(target.drop_m)}", yaw)
            except NotSettled as exc:
                left = self._leave_in_tray()
                raise NotSettled(
                    f"{exc}; {'left its block' if left else 'found no block'} in the tray"
                ) from None
            self.link.hover(p.swing_settle_s)
            self._descend(point, yaw)
            if self.magnet == "switchable":
                self.link.set_param("magnet.active", 0)
            # Settled, so that the thrust says what hangs under the drone and not how it climbs.
            self._fly_to(
                (x, y, p.cruise_z_m),
                speed=p.vertical_speed_m_s,
                tolerance_m=p.settle_tolerance_m,
                yaw_deg=yaw,
            )
            if not self._holding():
                return
            self.actor.log(
                "warning",
                f"the pad did not take the block at {_fmt(target.drop_m)} (try {attempt} of {p.drop_tries}; "
                f"{self._thrust_seen()})",
            )
        left = self._leave_in_tray()
        where = "left it in the tray" if left else "found no block under the drone at the tray"
        raise InTheWay(
            f"the block is still under the drone after {p.drop_tries} drop-offs at {_fmt(target.drop_m)}: "
            f"the pad's magnet did not take it, so something is in the way; {where}"
        )

    def _pick_from_supply(self) -> int:
        """Catch the next slot's block; the slot it came from. A slot whose block is not caught
        in pickup_tries is taken for empty (a pick beside it may have knocked its block off), and
        the next one is tried, up to pickup_slots of them."""
        tried: list[int] = []
        while len(tried) < self.profile.pickup_slots:
            slot = self.record.slots_used()
            if slot >= self.layout.supply_slots:
                raise SupplyEmpty(self._empty_supply())
            # The slot counts as used from the moment the drone goes for its block: if this
            # actor dies now, the block may be under the drone, and a restart leaves it in the tray.
            self.record.use_slot()
            if self._pick(slot):
                return slot
            tried.append(slot)
            if len(tried) < self.profile.pickup_slots:
                self.actor.log("warning", f"no block caught at supply slot {slot}: trying slot {slot + 1}")
        slots = " and ".join(str(s) for s in tried)
        raise NoBlockCaught(
            f"the drone caught no block at supply slot{'s' if len(tried) > 1 else ''} {slots}, "
            f"{self.profile.pickup_tries} tries each: check that the slots hold blocks, and the "
            "magnet; then `llmdrone drone refill` and send the build again"
        )

    def _empty_supply(self) -> str:
        return (
            f"the supply is empty: all {self.layout.supply_slots} pickup slots are used. Put a block "
            "back in each slot and run `llmdrone drone refill`, and the drone goes on"
        )

    def _pick(self, slot: int) -> bool:
        """Come down on the slot's block until the magnet catches it; try a bounded number of
        times, as the paper's operator did. Whether it caught."""
        p = self.profile
        sx, sy, sz = self.layout.supply_slot_m(slot)
        pick_z = sz + self.layout.block_m + self.layout.tether_m + p.pick_clearance_m
        for attempt in range(1, p.pickup_tries + 1):
            self._arrive((sx, sy, p.cruise_z_m), f"supply slot {slot}")
            if self._empty_thrust is None:
                self._empty_thrust = self.link.mean_thrust(p.hold_check_s)
            if self.magnet == "switchable":
                self.link.set_param("magnet.active", 1)
            self._descend((sx, sy, pick_z))
            # A caught block makes the drone sag until its thrust integrator catches up, as the
            # firmware's own comment on posCtlPid.thrustBase warns: climb back to cruise height
            # before flying on, so that the block clears whatever is on the pad.
            self._fly_to(
                (sx, sy, p.cruise_z_m),
                speed=p.vertical_speed_m_s,
                settle_s=p.climb_timeout_s,
                tolerance_m=p.settle_tolerance_m,
            )
            if self._holding():
                return True
            self.actor.log(
                "warning",
                f"no block caught at supply slot {slot} (try {attempt} of {p.pickup_tries}; "
                f"{self._thrust_seen()})",
            )
        return False

    def _set_thrust_base(self) -> None:
        """posCtlPid.thrustBase for the drone with half a block: as the firmware's comment says,
        more weight takes a higher base. Set once, it halves both the sag when a block is
        caught and the leap when it is let go. It is set from the vehicle's own base (36000 on
        a Crazyflie 2.1, 30000 on a Brushless), which the record keeps: a restarted drone actor
        reads back the base it set, until the vehicle reboots."""
        read = self.link.get_param("posCtlPid.thrustBase")
        stock = self.record.recalled(STOCK_THRUST_BASE)
        if stock is None or round(read) != self._base_with_half_a_block(stock):
            stock = read
            self.record.remember(STOCK_THRUST_BASE, stock)
        self.link.set_param("posCtlPid.thrustBase", self._base_with_half_a_block(stock))

    def _base_with_half_a_block(self, stock: float) -> int:
        return round(stock * (1 + self.layout.block_kg / self._mass_kg / 2))

    def _holding(self) -> bool:
        """Whether a block hangs under the drone, from the thrust it takes to hover."""
        self._hover_thrust = self.link.mean_thrust(self.profile.hold_check_s)
        return self._held(self._hover_thrust)

    def _thrust_seen(self) -> str:
        """What the last hold check judged from, for a warning."""
        return f"hover thrust {self._hover_thrust:.0f}, empty {self._empty_thrust or 0:.0f}"

    def _held(self, thrust: float, empty: float | None = None) -> bool:
        """Whether this thrust to hover is the empty drone's plus at least half a block's."""
        empty = empty or self._empty_thrust or thrust
        extra = self.layout.block_kg / self._mass_kg
        return thrust > empty * (1 + extra / 2)

    def _leave_in_tray(self) -> bool:
        """Let whatever hangs under the drone go in the tray; whether something did, from the
        thrust to hover before and after. A block that stays under the drone (it came down on
        the blocks left before it) is lowered again beside them; one that stays after
        TRAY_SPOTS is an error, since the drone cannot fly on with it."""
        p = self.profile
        tx, ty, tz = self.layout.tray_m
        known_empty = self._empty_thrust
        for attempt, dy in enumerate(TRAY_SPOTS_M, 1):
            self._fly_to((tx, ty + dy, p.cruise_z_m), tolerance_m=p.settle_tolerance_m)
            before = self.link.mean_thrust(p.hold_check_s)
            self._descend((tx, ty + dy, tz + self.layout.block_m + self.layout.tether_m + p.drop_clearance_m))
            self._fly_to(
                (tx, ty + dy, p.cruise_z_m), speed=p.vertical_speed_m_s, tolerance_m=p.settle_tolerance_m
            )
            after = self.link.mean_thrust(p.hold_check_s)
            if self._held(before, after):
                self._empty_thrust = after
                return True
            if known_empty is None or not self._held(after, known_empty):
                self._empty_thrust = known_empty or after
                return False
            self.actor.log(
                "warning", f"the tray did not take the block (try {attempt} of {len(TRAY_SPOTS_M)})"
            )
        raise FlightError(
            f"the tray did not take the block in {len(TRAY_SPOTS_M)} tries, and it is still under the "
            "drone: land the drone, take the block off its magnet and empty the tray"
        )

    def _takeoff(self) -> bool:
        """Check the battery, measure the resting height, arm, and take off. A vehicle locked
        by its supervisor (an emergency stop, a lost link) is rebooted first: it is on the
        floor. Whether it was."""
        p = self.profile
        state = self.link.state()
        rebooted = state.locked
        if rebooted:
            self.actor.log("warning", "the vehicle is locked by its supervisor: rebooting it")
            self.link.reboot()
            self._set_thrust_base()
            state = self.link.state()
        if state.battery_low or state.battery_v < p.min_takeoff_v:
            raise BatteryLow.at(state.battery_v)
        rest = state.position_m[2]
        low, high = ON_THE_FLOOR_M
        if not low <= rest <= high:
            raise PreflightError(
                f"the drone's estimate reads z = {rest:.3f} m before take-off, where a drone on the "
                f"floor reads {low:g} to {high:g} m: is the Lighthouse origin on the floor?"
            )
        self._rest_m = rest
        self.record.remember(REST_HEIGHT, rest)
        home = self.layout.home_m
        if math.dist(state.position_m[:2], home[:2]) > 0.05:
            self.actor.log("warning", f"the drone takes off at {_fmt(state.position_m)}, away from its home")
        self.link.arm()
        self._stop_asked = False
        self.link.takeoff(p.cruise_z_m + self._rest_m, p.takeoff_s)
        self._empty_thrust = None
        return rebooted

    def _land(self) -> None:
        p = self.profile
        self._fly_to(self._above(self.layout.home_m))
        self.link.land(p.land_s, self._rest_m)

    def _inside_fence(self, estimate_m: Vec3) -> bool:
        """The fence's floor is the floor: an estimate a little under it (noise, on the floor) is in."""
        x, y, z = estimate_m
        return self.layout.in_flight_volume((x, y, max(z - self._rest_m, 0.0)))

    def _airborne(self) -> bool:
        state = self.link.state()
        return state.flying and state.position_m[2] > self._rest_m + AIRBORNE_ABOVE_M

    def _end_flight(self, fault: InFlightFault) -> str:
        """After a fault in flight: straight down when positioning is lost, else the block (if
        any) to the tray and home. What it did, for the action's error."""
        try:
            if fault.land_in_place:
                self.link.land(self.profile.land_s, self._rest_m)
                return "the drone landed where it was"
            left = self._leave_in_tray()
            self._land()
            return "the drone left its block in the tray and landed at home" if left else "it landed at home"
        except (LinkError, FlightError, InFlightFault) as exc:
            self.actor.log("error", f"after {fault}: could not land: {exc}")
            return f"and it could not land: {exc}"

    def _land_if_battery_low(self) -> None:
        state = self.link.state()
        if state.battery_low:
            self.actor.log("warning", f"the battery is low ({state.battery_v:.2f} V): landing at home")
            self._land()
            self._wait_for_battery(BatteryLow.at(state.battery_v))

    def _wait_for_battery(self, why: BatteryLow) -> None:
        if str(why) != self._low_battery:
            self._low_battery = str(why)
            self.actor.log("warning", self._low_battery)

    def _fresh_battery(self) -> bool:
        """Whether the battery waited for is in. A swap powers the vehicle off, so the link drops
        and comes back with a full battery's voltage."""
        try:
            self.ready()
        except (LinkError, PreflightError):
            return False  # still booting, or the old battery is back in
        state = self.link.state()
        if state.battery_low or state.battery_v < self.profile.min_takeoff_v:
            return False
        self.actor.log("info", f"a fresh battery ({state.battery_v:.2f} V): flying on")
        self._low_battery = ""
        return True

    # --- flying, inside the fence ----------------------------------------------------------------

    def _above(self, point: Vec3) -> Vec3:
        return (point[0], point[1], self.profile.cruise_z_m)

    def _fly_to(
        self,
        point: Vec3,
        speed: float | None = None,
        settle_s: float | None = None,
        tolerance_m: float | None = None,
        yaw_deg: float = 0.0,
    ) -> Vec3:
        p = self.profile
        if not self.layout.in_flight_volume(point):
            raise Geofenced(self._outside(point))
        x, y, z = point
        ex, ey, ez = self.link.state().position_m
        here = (ex, ey, ez - self._rest_m)
        duration = p.duration_s(math.dist(here, point), speed or p.transit_speed_m_s)
        tolerance, settle = tolerance_m or p.waypoint_tolerance_m, settle_s or p.settle_timeout_s
        ax, ay, az = self.link.go_to((x, y, z + self._rest_m), duration, tolerance, settle, yaw_deg)
        return (ax, ay, az - self._rest_m)

    def _arrive(self, point: Vec3, what: str, yaw_deg: float = 0.0) -> None:
        """Settle over a slot or a cell before coming down, within the profile's arrival
        tolerance across; a drone that does not is not let come down there."""
        p = self.profile
        off = 0.0
        for attempt in range(1, p.arrival_tries + 1):
            at = self._fly_to(point, tolerance_m=p.settle_tolerance_m, yaw_deg=yaw_deg)
            off = math.dist(at[:2], point[:2])
            if off <= p.arrival_tolerance_m:
                return
            self.actor.log(
                "warning",
                f"the drone settled {1000 * off:.1f} mm across from {what} (try {attempt} of "
                f"{p.arrival_tries}; it comes down within {1000 * p.arrival_tolerance_m:.0f} mm)",
            )
        raise NotSettled(
            f"the drone did not settle over {what} within {1000 * p.arrival_tolerance_m:.0f} mm in "
            f"{p.arrival_tries} tries (last {1000 * off:.1f} mm off): too much wind, or a poor "
            "position estimate; it did not come down"
        )

    def _descend(self, point: Vec3, yaw_deg: float = 0.0) -> None:
        """Down to a point, the last approach_m slowly."""
        p = self.profile
        x, y, z = point
        self._fly_to(
            (x, y, z + p.approach_m),
            speed=p.vertical_speed_m_s,
            tolerance_m=p.settle_tolerance_m,
            yaw_deg=yaw_deg,
        )
        self._fly_to(
            point,
            speed=p.approach_speed_m_s,
            settle_s=p.touch_timeout_s,
            tolerance_m=p.touch_tolerance_m,
            yaw_deg=yaw_deg,
        )

    def _outside(self, point: Vec3) -> str:
        low, high = self.layout.flight_volume_m()
        return f"the setpoint {_fmt(point)} is outside the flight volume {_fmt(low)} to {_fmt(high)}"

    def _refuse(self, target: DroneTarget, error: str, failure: Failure, quiet: bool = False) -> PlaceResult:
        if not quiet:
            self.actor.log("error", f"action {target.action_id} failed: {error}")
        return PlaceResult(
            build_id=target.build_id, action_id=target.action_id, ok=False, error=error, failure=failure
        )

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


def _link_message(exc: LinkError) -> str:
    text = str(exc)
    return text if text.startswith(LINK_LOST) else f"{LINK_LOST} failed: {text}"


def _fmt(point: Vec3) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in point) + ") m"
