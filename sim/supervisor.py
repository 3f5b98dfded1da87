"""The simulated Crazyflie's supervisor: the state machine that decides whether the motors may run
and whether the high-level commander takes commands.

Written from crazyflie-firmware 2026.08, not copied: the states and their transitions from
src/modules/src/supervisor_state_machine.c; the conditions, the 2 s flying hysteresis, the 30 s
preflight and 3 s landing timeouts, the 1 s emergency-stop watchdog, auto-arming and the info
bitfield from src/modules/src/supervisor.c and src/platform/interface/platform_defaults.h; arming,
crash recovery and the emergency stop from src/modules/src/crtp_supervisor.c.

Left out: the motors' RPM checks of a brushless ESC (taken as always passing), deck faults, and
the accelerometer's tumble check, for which the sim's hard landing (sim/flight.py) stands in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum, IntFlag


class State(IntEnum):
    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    ARMING = 3
    READY_TO_FLY = 4
    FLYING = 5
    LANDED = 6
    RESET = 7
    WARNING_LEVEL_OUT = 8
    EXCEPT_FREE_FALL = 9
    LOCKED = 10
    CRASHED = 11


class Condition(IntFlag):
    NONE = 0
    ARMED = 1 << 0
    IS_FLYING = 1 << 1
    IS_TUMBLED = 1 << 2
    COMMANDER_WDT_WARNING = 1 << 3
    COMMANDER_WDT_TIMEOUT = 1 << 4
    EMERGENCY_STOP = 1 << 5
    IS_CRASHED = 1 << 6
    PREFLIGHT_TIMEOUT = 1 << 7
    LANDING_TIMEOUT = 1 << 8


IS_FLYING_HYSTERESIS_S = 2.0
"""The firmware says it flies until its motors have idled this long."""
PREFLIGHT_TIMEOUT_S = 30.0
"""Armed and ready, but no take-off this long: disarmed."""
LANDING_TIMEOUT_S = 3.0
"""Landed this long: reset, which disarms."""
EMERGENCY_STOP_WATCHDOG_S = 1.0
"""Once fed, the emergency-stop watchdog stops the vehicle when not fed again within this."""
COMMANDER_WDT_WARNING_S = 0.5
COMMANDER_WDT_TIMEOUT_S = 2.0
"""Low-level setpoints that stop coming: level out after the first, lock after the second."""

C = Condition
Rule = Callable[[Condition], bool]
TRANSITIONS: dict[State, list[tuple[State, Rule]]] = {
    State.NOT_INITIALIZED: [(State.PRE_FLIGHT_CHECKS_NOT_PASSED, lambda c: True)],
    State.PRE_FLIGHT_CHECKS_NOT_PASSED: [
        (State.EXCEPT_FREE_FALL, lambda c: bool(c & C.EMERGENCY_STOP)),
        (State.PRE_FLIGHT_CHECKS_PASSED, lambda c: not c & C.IS_TUMBLED),
    ],
    State.PRE_FLIGHT_CHECKS_PASSED: [
        (State.EXCEPT_FREE_FALL, lambda c: bool(c & C.EMERGENCY_STOP)),
        (State.PRE_FLIGHT_CHECKS_NOT_PASSED, lambda c: bool(c & C.IS_TUMBLED)),
        (State.ARMING, lambda c: bool(c & C.ARMED) and not c & C.IS_TUMBLED),
    ],
    State.ARMING: [
        (State.EXCEPT_FREE_FALL, lambda c: bool(c & C.EMERGENCY_STOP)),
        (State.PRE_FLIGHT_CHECKS_NOT_PASSED, lambda c: bool(c & C.IS_TUMBLED) or not c & C.ARMED),
        (State.READY_TO_FLY, lambda c: True),  # the RPM check at arming: always passes here
    ],
    State.READY_TO_FLY: [
        (State.EXCEPT_FREE_FALL, lambda c: bool(c & C.EMERGENCY_STOP)),
        (
            State.PRE_FLIGHT_CHECKS_NOT_PASSED,
            lambda c: bool(c & (C.IS_TUMBLED | C.PREFLIGHT_TIMEOUT)) or not c & C.ARMED,
        ),
        (State.FLYING, lambda c: bool(c & C.IS_FLYING)),
    ],
    State.FLYING: [
        (State.EXCEPT_FREE_FALL, lambda c: bool(c & (C.COMMANDER_WDT_TIMEOUT | C.EMERGENCY_STOP))),
        (State.CRASHED, lambda c: bool(c & C.IS_TUMBLED)),
        (State.RESET, lambda c: not c & C.ARMED),
        (State.WARNING_LEVEL_OUT, lambda c: bool(c & C.COMMANDER_WDT_WARNING)),
        (State.LANDED, lambda c: not c & C.IS_FLYING),
    ],
    State.LANDED: [
        (State.RESET, lambda c: bool(c & C.LANDING_TIMEOUT) or not c & C.ARMED),
        (State.FLYING, lambda c: bool(c & C.IS_FLYING)),
    ],
    State.RESET: [(State.PRE_FLIGHT_CHECKS_NOT_PASSED, lambda c: True)],
    State.WARNING_LEVEL_OUT: [
        (
            State.EXCEPT_FREE_FALL,
            lambda c: bool(c & (C.COMMANDER_WDT_TIMEOUT | C.IS_TUMBLED | C.EMERGENCY_STOP)),
        ),
        (State.FLYING, lambda c: not c & (C.COMMANDER_WDT_WARNING | C.COMMANDER_WDT_TIMEOUT)),
    ],
    State.EXCEPT_FREE_FALL: [(State.LOCKED, lambda c: True)],
    State.LOCKED: [],
    State.CRASHED: [
        (State.PRE_FLIGHT_CHECKS_NOT_PASSED, lambda c: not c & (C.IS_CRASHED | C.IS_TUMBLED)),
        (State.LOCKED, lambda c: bool(c & C.EMERGENCY_STOP)),
    ],
}
"""Each state's transitions in the order the firmware tries them; the first whose rule holds wins."""

ARMED_STATES = {State.ARMING, State.READY_TO_FLY, State.FLYING, State.WARNING_LEVEL_OUT, State.LANDED}
"""The states that keep arming; entering any other disarms, and these are where motors may run."""
CAN_FLY_STATES = {State.READY_TO_FLY, State.FLYING, State.WARNING_LEVEL_OUT, State.LANDED}


@dataclass
class Supervisor:
    """One vehicle's supervisor. The vehicle tells it the time and what its motors and the
    commanders do, once a physics step; it answers what may run."""

    auto_arming: bool
    state: State = State.NOT_INITIALIZED
    armed: bool = False
    crashed: bool = False
    tumbled: bool = False
    emergency_stop: bool = False
    """Asked for over CRTP (supervisor or localization port) or by the stabilizer.stop param;
    it stays set until the vehicle reboots."""
    watchdog_fed_s: float | None = None
    low_level_setpoint_s: float | None = None
    """When the last low-level setpoint came; None while the high-level commander flies."""
    thrust_over_idle_s: float | None = None
    armed_at_s: float = 0.0
    landed_at_s: float | None = None

    # --- requests over CRTP ----------------------------------------------------------------------

    def request_arming(self, arm: bool) -> bool:
        """supervisorRequestArming: arming is only possible once the preflight checks pass."""
        if arm == self.armed:
            return True
        if arm and self.state != State.PRE_FLIGHT_CHECKS_PASSED:
            return False
        self.armed = arm
        return True

    def request_recovery(self) -> bool:
        """supervisorRequestCrashRecovery(true): clears a crash once the vehicle is upright."""
        if not self.crashed:
            return True
        if self.tumbled:
            return False
        self.crashed = False
        return True

    def feed_watchdog(self, now_s: float) -> None:
        self.watchdog_fed_s = now_s

    # --- once a step -----------------------------------------------------------------------------

    def update(self, now_s: float, thrust_over_idle: bool) -> State:
        if thrust_over_idle:
            self.thrust_over_idle_s = now_s
        conditions = self._conditions(now_s)
        for new, rule in TRANSITIONS[self.state]:
            if rule(conditions):
                if new != self.state:
                    self._enter(new, now_s)
                break
        return self.state

    def _conditions(self, now_s: float) -> Condition:
        c = C.NONE
        if self.armed:
            c |= C.ARMED
        since_thrust = None if self.thrust_over_idle_s is None else now_s - self.thrust_over_idle_s
        if since_thrust is not None and since_thrust < IS_FLYING_HYSTERESIS_S:
            c |= C.IS_FLYING
        if self.tumbled:
            c |= C.IS_TUMBLED
        if self.low_level_setpoint_s is not None:
            age = now_s - self.low_level_setpoint_s
            if age > COMMANDER_WDT_WARNING_S:
                c |= C.COMMANDER_WDT_WARNING
            if age > COMMANDER_WDT_TIMEOUT_S:
                c |= C.COMMANDER_WDT_TIMEOUT
        fed = self.watchdog_fed_s
        if self.emergency_stop or (fed is not None and now_s >= fed + EMERGENCY_STOP_WATCHDOG_S):
            c |= C.EMERGENCY_STOP
        if self.crashed:
            c |= C.IS_CRASHED
        if self.state == State.READY_TO_FLY and now_s - self.armed_at_s > PREFLIGHT_TIMEOUT_S:
            c |= C.PREFLIGHT_TIMEOUT
        if self.landed_at_s is not None and now_s - self.landed_at_s > LANDING_TIMEOUT_S:
            c |= C.LANDING_TIMEOUT
        return c

    def _enter(self, new: State, now_s: float) -> None:
        self.state = new
        if new == State.READY_TO_FLY:
            self.armed_at_s = now_s
        if new == State.LANDED:
            self.landed_at_s = now_s
        if new == State.CRASHED:
            self.crashed = True
        if new not in ARMED_STATES:
            self.armed = False
        if self.auto_arming and new == State.PRE_FLIGHT_CHECKS_PASSED:
            self.armed = True

    # --- what it says ----------------------------------------------------------------------------

    @property
    def can_fly(self) -> bool:
        return self.state in CAN_FLY_STATES

    @property
    def motors_allowed(self) -> bool:
        return self.state in ARMED_STATES

    @property
    def is_flying(self) -> bool:
        return self.state in (State.FLYING, State.WARNING_LEVEL_OUT)

    def bitfield(self, hl_active: bool, hl_finished: bool, hl_disabled: bool) -> int:
        """supervisor.info, bit by bit as updateLogData sets it and cflib's Supervisor reads it."""
        bits = (
            self.state == State.PRE_FLIGHT_CHECKS_PASSED,
            self.armed,
            self.auto_arming,
            self.can_fly,
            self.is_flying,
            self.tumbled,
            self.state == State.LOCKED,
            self.crashed,
            hl_active,
            hl_finished,
            hl_disabled,
        )
        return sum(1 << i for i, bit in enumerate(bits) if bit)
