"""The simulated Crazyflie's firmware rules, stepped in memory: its supervisor's states, arming,
timeouts, watchdogs and lock (sim/supervisor.py), and the high-level commander's and the power
manager's rules on the vehicle (sim/flight.py), each as crazyflie-firmware 2026.08 has it."""

from __future__ import annotations

import numpy as np
import pytest

from llmdrone.sim.flight import Vehicle
from llmdrone.sim.models import MODELS
from llmdrone.sim.supervisor import State, Supervisor

DT = 0.01


def run(vehicle: Vehicle, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        vehicle.step(DT, np.zeros(3))


def resting(model: str) -> Vehicle:
    m = MODELS[model]
    vehicle = Vehicle(position_m=np.array([0.0, 0.0, m.rest_height_m]), model=m)
    run(vehicle, 0.1)
    return vehicle


def test_a_crazyflie_21_arms_itself_and_a_brushless_waits_to_be_armed():
    assert resting("cf21").supervisor.can_fly
    brushless = resting("cf21bl")
    assert brushless.supervisor.state == State.PRE_FLIGHT_CHECKS_PASSED and not brushless.supervisor.can_fly
    brushless.takeoff(0.3, None, 1.0)
    run(brushless, 1.5)
    assert not brushless.airborne, "the high-level commander drops a take-off while it cannot fly"
    assert brushless.arm(True)
    run(brushless, 0.05)
    assert brushless.supervisor.state == State.READY_TO_FLY


def test_a_brushless_disarms_3_s_after_landing_and_30_s_after_arming_without_a_take_off():
    v = resting("cf21bl")
    v.arm(True)
    run(v, 29.0)
    assert v.supervisor.can_fly
    run(v, 1.5)
    assert not v.supervisor.armed, "the preflight timeout disarmed it"
    v.arm(True)
    run(v, 0.05)
    v.takeoff(0.3, None, 1.0)
    run(v, 2.0)
    assert v.airborne and v.flying
    v.land(MODELS["cf21bl"].rest_height_m, None, 1.0)
    run(v, 1.5)
    assert not v.airborne and v.flying, "the flag still says flying, for 2 s after the motors stop"
    run(v, 2.0)
    assert v.supervisor.state == State.LANDED and v.supervisor.armed
    run(v, 3.1)
    assert not v.supervisor.armed and not v.supervisor.can_fly, "3 s landed: reset, disarmed"


def test_a_take_off_while_flying_is_refused_and_a_go_to_from_idle_lifts_off():
    v = resting("cf21")
    v.takeoff(0.3, None, 1.0)
    run(v, 1.5)
    v.takeoff(0.6, None, 1.0)
    run(v, 1.5)
    assert v.position_m[2] == pytest.approx(0.3, abs=0.02), "a second take-off is refused"
    grounded = resting("cf21")
    grounded.go_to((0.0, 0.0, 0.2, 0.0), 1.0, relative=False, linear=False)
    run(grounded, 2.0)
    assert grounded.position_m[2] == pytest.approx(0.2, abs=0.02), "go_to from idle lifted it off"


def test_the_emergency_stop_watchdog_stops_a_vehicle_a_second_after_its_last_feed_and_locks_it():
    v = resting("cf21")
    v.takeoff(0.3, None, 1.0)
    for _ in range(30):  # fed every 0.1 s while the link is up
        v.feed_watchdog()
        run(v, 0.1)
    assert v.airborne
    run(v, 0.9)
    assert v.airborne, "not before a second"
    run(v, 0.5)
    assert not v.motors_on and v.supervisor.state == State.LOCKED
    v.recover()
    v.arm(True)
    run(v, 1.0)
    assert v.supervisor.state == State.LOCKED, "only a reboot frees a locked vehicle"
    v.reboot()
    run(v, 2.5)
    assert v.supervisor.can_fly


def test_a_fall_reads_as_a_crash_that_a_recovery_request_clears():
    v = resting("cf21")
    v.takeoff(0.5, None, 1.0)
    run(v, 2.0)
    v.low_level_setpoint(0.0)  # cflib's close_link in flight: the motors stop
    run(v, 1.0)
    assert v.supervisor.state == State.CRASHED and v.supervisor.crashed
    assert v.recover()
    run(v, 0.1)
    assert v.supervisor.can_fly


def test_a_battery_critical_for_5_s_shuts_the_vehicle_down_in_the_air():
    v = resting("cf21")
    v.battery.charge, v.battery.capacity_ah = 0.12, 0.01
    v.takeoff(0.3, None, 1.0)
    run(v, 2.0)
    assert v.airborne and v.on_air
    run(v, 30.0)
    assert v.battery.shut_down and not v.on_air and not v.radio_on and not v.airborne


def test_each_models_thrust_base_holds_its_mass():
    for name, model in MODELS.items():
        v = resting(name)
        assert v.thrust_base_units == model.thrust_base
        assert v.hover_thrust_units() == pytest.approx(model.thrust_base), name


def test_the_supervisors_bitfield_is_what_cflib_decodes():
    s = Supervisor(auto_arming=True, state=State.READY_TO_FLY, armed=True)
    assert s.bitfield(hl_active=False, hl_finished=True, hl_disabled=False) == 0b10_0000_1110
