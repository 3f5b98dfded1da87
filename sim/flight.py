"""How the simulated Crazyflie flies: the high-level commander's planner, the firmware's cascaded
position controller, a Lighthouse position estimate with its errors, and the battery.

Where each number comes from:

- Each model's mass, thrust base, battery and arming: sim/models.py. Its supervisor:
  sim/supervisor.py.
- Hover at the thrust base (thrust never below 20000 in flight), position P gain 2.0,
  velocity PI gains 25 and 1 (x, y, in
  degrees of tilt per m/s) and 25 and 15 (z, in thousands of thrust units per m/s), tilt limit
  20 degrees, velocity limit 1 m/s: the firmware's platform_defaults_cf2.h and
  position_controller_pid.c. The firmware's small position I term in z (0.5) is left out: with
  the velocity I term it makes a slow mode that holds a drone below its setpoint for seconds
  after its thrust base changes. With these the closed loop rings at about 0.47 Hz with a damping
  ratio of about 0.73 in x and y, so the drone overshoots a step a little and settles in about
  two seconds.
- Battery: 250 mAh, about 7 minutes of hover (datasheet), so about 2.1 A in hover; the
  Brushless's 350 mAh at the same current. Low battery below the model's low voltage for 5 s;
  on a low battery, 5 s below the critical voltage shuts the system down, in the air or not
  (pm_stm32f4.c). The open-circuit curve and the 80 mOhm internal resistance are ours, typical of
  a small 1S LiPo.
- The high-level commander (crtp_commander_high_level.c, planner.c): it takes no command while
  the supervisor says the vehicle cannot fly, and stops its plan when that happens in flight; a
  take-off only from idle; a go_to from idle starts from the estimate, so it lifts the vehicle
  off the floor.
- The Kalman filter caps its position variance at 100 (kalman_core.c's MAX_COVARIANCE); with the
  base stations lost the variance grows towards it, at a rate of ours.
- The go_to path: a 7th-degree polynomial with zero velocity, acceleration and jerk at both ends,
  as cflib's high_level_commander.go_to describes for a start at hover.
- The attitude loop's 60 ms lag is our estimate; it adds the overshoot that a tilting drone has.
"""

from __future__ import annotations

import itertools
import math
import random
import threading
from dataclasses import dataclass, field

import numpy as np

from llmdrone.sim.models import DEFAULT_MODEL, MODELS, Model
from llmdrone.sim.supervisor import Supervisor

G = 9.81
THRUST_UNITS_MAX = 65535
BOOT_S = 2.0
"""From power-on to a radio that answers; our estimate of a Crazyflie 2.1's bootloader wait."""


MAX_VARIANCE = 100.0
"""The Kalman filter's cap on a position variance (kalman_core.c)."""
VARIANCE_GROWTH_PER_S = 0.5
"""How fast the position variance grows with no base station seen: ours."""
HARD_LANDING_M_S = 0.8
"""Hitting the floor faster than this is a fall, which the supervisor takes for a crash."""
TUMBLED_FOR_S = 0.2
"""How long a fall reads as tumbled, before the vehicle lies still and upright."""


@dataclass(frozen=True)
class Airframe:
    mass_kg: float = 0.0297
    thrust_base: float = 36000.0
    """The thrust units that hold mass_kg: the firmware's hover base."""
    max_tilt_deg: float = 20.0
    max_speed_m_s: float = 1.0
    attitude_lag_s: float = 0.06

    @classmethod
    def of(cls, model: Model) -> Airframe:
        return cls(mass_kg=model.mass_kg, thrust_base=model.thrust_base)

    @property
    def newtons_per_unit(self) -> float:
        return self.mass_kg * G / self.thrust_base


@dataclass(frozen=True)
class Gains:
    pos_kp: float = 2.0
    vel_xy_kp_deg: float = 25.0
    vel_xy_ki_deg: float = 1.0
    vel_z_kp_units: float = 25000.0
    vel_z_ki_units: float = 15000.0
    thrust_min_units: float = 20000.0


@dataclass(frozen=True)
class Errors:
    """What makes a placement go wrong. Presets live in sim/presets.py."""

    estimate_bias_m: float = 0.0
    """Standard deviation of the Lighthouse estimate's bias, drawn per flight (each take-off)."""
    estimate_noise_m: float = 0.0
    """Standard deviation of the estimate's slowly wandering error."""
    estimate_noise_tau_s: float = 0.5
    gust_n: float = 0.0
    """Standard deviation of the horizontal wind force on the drone."""
    gust_tau_s: float = 1.0
    lighthouse: bool = True
    """Whether the base stations are seen at all."""


def _smooth(tau: float) -> tuple[float, float, float]:
    """s, ds/dtau, d2s/dtau2 of the rest-to-rest 7th-degree polynomial on [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    t2, t3, t4 = tau * tau, tau**3, tau**4
    s = t4 * (35 - 84 * tau + 70 * t2 - 20 * t3)
    ds = t3 * (140 - 420 * tau + 420 * t2 - 140 * t3)
    dds = t2 * (420 - 1680 * tau + 2100 * t2 - 840 * t3)
    return s, ds, dds


@dataclass
class Segment:
    start: np.ndarray
    """x, y, z, yaw at the start."""
    end: np.ndarray
    t0_s: float
    duration_s: float
    linear: bool = False
    then_stop: bool = False
    """A landing: the motors stop when it ends."""

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Setpoint position (x, y, z, yaw), velocity and acceleration at a time."""
        delta = self.end - self.start
        tau = (t_s - self.t0_s) / self.duration_s
        if self.linear:
            inside = 0.0 <= tau < 1.0
            s, ds, dds = min(max(tau, 0.0), 1.0), (1.0 if inside else 0.0), 0.0
        else:
            s, ds, dds = _smooth(tau)
        return self.start + s * delta, delta * ds / self.duration_s, delta * dds / self.duration_s**2

    def done(self, t_s: float) -> bool:
        return t_s >= self.t0_s + self.duration_s


@dataclass
class Battery:
    capacity_ah: float = 0.25
    hover_current_a: float = 2.1
    idle_current_a: float = 0.05
    resistance_ohm: float = 0.08
    low_v: float = 3.2
    critical_v: float = 3.0
    low_for_s: float = 5.0
    charge: float = 1.0
    """State of charge, 0 to 1."""
    current_a: float = 0.0
    _low_since_s: float | None = None
    _critical_since_s: float | None = None
    low: bool = False
    shut_down: bool = False
    """On a low battery, critical for low_for_s: the firmware powered the system off."""

    @classmethod
    def of(cls, model: Model) -> Battery:
        return cls(capacity_ah=model.capacity_ah, low_v=model.low_v, critical_v=model.critical_v)

    _CURVE = ((0.0, 3.0), (0.05, 3.3), (0.1, 3.5), (0.3, 3.7), (0.6, 3.85), (0.9, 4.05), (1.0, 4.2))

    def open_circuit_v(self) -> float:
        points = self._CURVE
        for (c0, v0), (c1, v1) in itertools.pairwise(points):
            if self.charge <= c1:
                return v0 + (v1 - v0) * (max(self.charge, c0) - c0) / (c1 - c0)
        return points[-1][1]

    @property
    def voltage(self) -> float:
        return self.open_circuit_v() - self.current_a * self.resistance_ohm

    def step(self, dt_s: float, t_s: float, thrust_ratio: float) -> None:
        """thrust_ratio: thrust over hover thrust, 0 with the motors off. Motor current grows
        with thrust to the power 1.5, as the power of a propeller does."""
        self.current_a = self.idle_current_a + self.hover_current_a * max(thrust_ratio, 0.0) ** 1.5
        self.charge = max(0.0, self.charge - self.current_a * dt_s / 3600.0 / self.capacity_ah)
        if self.voltage >= self.low_v:
            self._low_since_s = None
        elif self._low_since_s is None:
            self._low_since_s = t_s
        elif t_s - self._low_since_s >= self.low_for_s:
            self.low = True
        if self.voltage >= self.critical_v or not self.low:
            self._critical_since_s = None
        elif self._critical_since_s is None:
            self._critical_since_s = t_s
        elif t_s - self._critical_since_s >= self.low_for_s:
            self.shut_down = True

    @property
    def pm_state(self) -> int:
        """The firmware's PMStates: 0 battery, 3 lowPower."""
        return 3 if self.low else 0


class _Wander:
    """A seeded Ornstein-Uhlenbeck process in three axes: an error that drifts and comes back."""

    def __init__(self, sigma: float, tau_s: float, rng: random.Random, axes: int = 3) -> None:
        self.sigma, self.tau_s, self.rng = sigma, tau_s, rng
        self.value = np.zeros(axes)

    def step(self, dt_s: float) -> np.ndarray:
        if self.sigma > 0:
            a = math.exp(-dt_s / self.tau_s)
            shock = np.array([self.rng.gauss(0, 1) for _ in self.value])
            self.value = a * self.value + self.sigma * math.sqrt(1 - a * a) * shock
        return self.value


@dataclass
class Vehicle:
    """One Crazyflie: its true state, what its firmware believes, and the commands it takes.

    The CRTP thread gives commands and reads logs while the sim thread steps, so every public
    method takes the lock. position_m is the Lighthouse deck's, the estimate's reference point;
    landed, it rests the model's rest_height_m above the floor."""

    position_m: np.ndarray
    errors: Errors = field(default_factory=Errors)
    rng: random.Random = field(default_factory=random.Random)
    model: Model = field(default_factory=lambda: MODELS[DEFAULT_MODEL])
    gains: Gains = field(default_factory=Gains)
    t_s: float = 0.0
    yaw_rad: float = 0.0
    thrust_units: float = 0.0
    motors_on: bool = False
    segment: Segment | None = None
    hold: np.ndarray | None = None
    """The setpoint (x, y, z, yaw) held after a segment ends."""
    scripted_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """An estimate error a test sets on purpose (see sim/engine.py's --misplace)."""
    boots: int = 1
    """How many times the vehicle has been powered on: its firmware forgets all it was told."""
    on_air_from_s: float = 0.0
    """While booting, the radio answers nothing."""
    lighthouse_lost_from_s: float | None = None
    """From then on no base station is seen (a fault a test or the sim's options set)."""
    main_off: bool = False
    """The main processor powered down by the radio's bootloader command (cflib's PowerSwitch);
    the radio chip stays up and takes the command that powers it up again."""

    def __post_init__(self) -> None:
        self.lock = threading.RLock()
        self.airframe = Airframe.of(self.model)
        self.battery = Battery.of(self.model)
        self.supervisor = Supervisor(auto_arming=not self.model.requires_arming)
        self.thrust_base_units = self.model.thrust_base
        """The firmware's posCtlPid.thrustBase: the thrust it expects to hover with. A pilot who
        adds weight raises it (the firmware's own comment says so); otherwise the drone sags
        until its integrators catch up."""
        self.position_m = np.asarray(self.position_m, float)
        self.velocity_m_s = np.zeros(3)
        self._tilt = np.zeros(2)
        self._vel_integral = np.zeros(3)
        self._bias = np.zeros(3)
        self._noise = _Wander(self.errors.estimate_noise_m, self.errors.estimate_noise_tau_s, self.rng)
        self._gust = _Wander(self.errors.gust_n, self.errors.gust_tau_s, self.rng, axes=2)
        self._reset_at_s = -1e9
        self._tumbled_until_s = -1.0
        self.ground_z_m = float(self.position_m[2])

    # --- what the firmware believes --------------------------------------------------------------

    @property
    def estimate_m(self) -> np.ndarray:
        return self.position_m + self._bias + self._noise.value + self.scripted_offset_m

    @property
    def sees_base_stations(self) -> bool:
        lost = self.lighthouse_lost_from_s is not None and self.t_s >= self.lighthouse_lost_from_s
        return self.errors.lighthouse and not lost

    @property
    def lighthouse_status(self) -> int:
        return 2 if self.sees_base_stations else 0

    def position_variance(self) -> float:
        """The Kalman filter's position variance: large after a reset, settling as sweeps come
        in; growing, up to its cap, once they stop."""
        if not self.errors.lighthouse:
            return MAX_VARIANCE
        if not self.sees_base_stations:
            assert self.lighthouse_lost_from_s is not None
            return min(MAX_VARIANCE, 1e-5 + VARIANCE_GROWTH_PER_S * (self.t_s - self.lighthouse_lost_from_s))
        since = self.t_s - self._reset_at_s
        return min(MAX_VARIANCE, 1e-5 + math.exp(-since / 0.2))

    @property
    def flying(self) -> bool:
        """What the supervisor says: flying until the motors have idled for 2 s."""
        return self.supervisor.is_flying

    @property
    def airborne(self) -> bool:
        return self.position_m[2] > self.ground_z_m + 0.01

    @property
    def on_air(self) -> bool:
        """Whether the firmware answers CRTP: booted, and powered."""
        return self.t_s >= self.on_air_from_s and self.radio_on and not self.main_off

    @property
    def radio_on(self) -> bool:
        """Whether the radio chip answers at all: not once the battery has shut the system down."""
        return not self.battery.shut_down

    def power_main(self, on: bool) -> None:
        """The bootloader's commands to the main processor: off, or on, which boots it afresh."""
        with self.lock:
            if on and self.main_off:
                self.reboot()
            elif not on:
                self.main_off = True
                self._stop_plan()

    @property
    def planner_state(self) -> str:
        """The high-level commander's planner: idle (motors off), flying, or landing."""
        if not self.motors_on or (self.segment is None and self.hold is None):
            return "idle"
        return "landing" if self.segment is not None and self.segment.then_stop else "flying"

    # --- commands (from CRTP) --------------------------------------------------------------------

    def reset_estimator(self) -> None:
        with self.lock:
            self._reset_at_s = self.t_s

    def arm(self, on: bool) -> bool:
        with self.lock:
            return self.supervisor.request_arming(on)

    def recover(self) -> bool:
        with self.lock:
            return self.supervisor.request_recovery()

    def emergency_stop(self) -> None:
        with self.lock:
            self.supervisor.emergency_stop = True
            self._stop_plan()

    def feed_watchdog(self) -> None:
        with self.lock:
            self.supervisor.feed_watchdog(self.t_s)

    def low_level_setpoint(self, thrust: float) -> None:
        """A low-level setpoint outranks the high-level commander; this sim flies only the
        latter, so a zero-thrust one (what cflib's close_link sends) stops the motors."""
        with self.lock:
            self.supervisor.low_level_setpoint_s = self.t_s
            if thrust == 0:
                self._stop_plan()

    def takeoff(self, height_m: float, yaw_rad: float | None, duration_s: float) -> None:
        with self.lock:
            if not self.supervisor.can_fly or self.planner_state != "idle" or duration_s <= 0:
                return
            self._high_level()
            sigma = self.errors.estimate_bias_m
            self._bias = np.array([self.rng.gauss(0, sigma), self.rng.gauss(0, sigma), 0.0])
            x, y, _ = self.estimate_m
            start = self._current_setpoint()
            end = np.array([x, y, height_m, self.yaw_rad if yaw_rad is None else yaw_rad])
            start[:2] = end[:2]
            self.motors_on = True
            self._vel_integral[:] = 0
            self._start(start, end, duration_s)

    def land(self, height_m: float, yaw_rad: float | None, duration_s: float) -> None:
        with self.lock:
            if not self.supervisor.can_fly or self.planner_state != "flying" or duration_s <= 0:
                return
            self._high_level()
            start = self._current_setpoint()
            end = start.copy()
            end[2] = height_m
            if yaw_rad is not None:
                end[3] = yaw_rad
            self._start(start, end, duration_s, then_stop=True)

    def go_to(
        self, target: tuple[float, float, float, float], duration_s: float, *, relative: bool, linear: bool
    ) -> None:
        """From idle too: the plan starts from the estimate, and lifts the vehicle off."""
        with self.lock:
            if not self.supervisor.can_fly or duration_s <= 0:
                return
            self._high_level()
            if not self.motors_on:
                self.motors_on = True
                self._vel_integral[:] = 0
            start = self._current_setpoint()
            end = np.asarray(target, float) + (start if relative else 0.0)
            self._start(start, end, duration_s, linear=linear)

    def stop(self) -> None:
        """The high-level commander's stop: the motors turn off, wherever the drone is."""
        with self.lock:
            self._stop_plan()

    def _stop_plan(self) -> None:
        self.segment = None
        self.hold = None
        self.motors_on = False

    def _high_level(self) -> None:
        """A high-level command takes over from low-level setpoints."""
        self.supervisor.low_level_setpoint_s = None

    def _current_setpoint(self) -> np.ndarray:
        if self.segment is not None:
            return self.segment.at(self.t_s)[0]
        if self.hold is not None:
            return self.hold.copy()
        return np.array([*self.estimate_m, self.yaw_rad])

    def _start(
        self,
        start: np.ndarray,
        end: np.ndarray,
        duration_s: float,
        *,
        linear: bool = False,
        then_stop: bool = False,
    ) -> None:
        self.segment = Segment(start, end, self.t_s, duration_s, linear=linear, then_stop=then_stop)

    # --- from the operator -----------------------------------------------------------------------

    def swap_battery(self) -> None:
        """A fresh battery, put in by hand: the vehicle powers off and boots again."""
        self.reboot(fresh_battery=True)

    def reboot(self, fresh_battery: bool = False) -> None:
        """A power cycle: the vehicle boots again, disarmed and unlocked, with its estimator
        restarted and its params at their defaults."""
        with self.lock:
            charge = 1.0 if fresh_battery else self.battery.charge
            capacity = self.battery.capacity_ah
            self.battery = Battery.of(self.model)
            self.battery.charge, self.battery.capacity_ah = charge, capacity
            self.supervisor = Supervisor(auto_arming=not self.model.requires_arming)
            self.thrust_base_units = self.model.thrust_base
            self.motors_on, self.segment, self.hold = False, None, None
            self.main_off = False
            self._reset_at_s = self.t_s + BOOT_S
            self.on_air_from_s = self.t_s + BOOT_S
            self.boots += 1

    # --- physics (from the sim thread) -----------------------------------------------------------

    def step(self, dt_s: float, load_force_n: np.ndarray) -> None:
        """Advance by one physics step. load_force_n: what the hanging block pulls with."""
        with self.lock:
            self.t_s += dt_s
            self._noise.step(dt_s)
            gust = self._gust.step(dt_s)
            self._supervise()
            setpoint = self._setpoint()
            af = self.airframe
            force = load_force_n + np.array([gust[0], gust[1], -af.mass_kg * G])
            if setpoint is None:
                self.thrust_units = 0.0
            else:
                force += self._control(dt_s, *setpoint)
            self.velocity_m_s += force / af.mass_kg * dt_s
            self.position_m += self.velocity_m_s * dt_s
            self._touch_ground()
            hover = af.mass_kg * G / af.newtons_per_unit
            self.battery.step(dt_s, self.t_s, self.thrust_units / hover if self.motors_on else 0.0)

    def _supervise(self) -> None:
        """The supervisor's step; a vehicle that may not fly has its plan stopped, as the
        stabilizer blocks the high-level commander, and a shut-down one runs nothing."""
        if not self.on_air:  # booting or powered down: nothing runs
            self._stop_plan()
            return
        sup = self.supervisor
        sup.tumbled = self.t_s < self._tumbled_until_s
        sup.update(self.t_s, self.motors_on and self.thrust_units > 0)
        if self.battery.shut_down or not sup.can_fly or not sup.motors_allowed:
            self._stop_plan()

    def _setpoint(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if not self.motors_on:
            return None
        if self.segment is not None:
            pos, vel, acc = self.segment.at(self.t_s)
            if self.segment.done(self.t_s):
                landing = self.segment.then_stop
                self.segment, self.hold = None, pos
                if landing:
                    self.motors_on, self.hold = False, None
                    return None
            return pos, vel, acc
        if self.hold is None:
            return None
        return self.hold, np.zeros(4), np.zeros(4)

    def _control(self, dt_s: float, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> np.ndarray:
        """The firmware's cascade: position P to a velocity setpoint, velocity PI to tilt (x, y)
        and thrust (z). Returns the force that the rotors give."""
        af, k = self.airframe, self.gains
        self.yaw_rad = float(pos[3])
        error = pos[:3] - self.estimate_m
        vel_sp = np.clip(vel[:3] + k.pos_kp * error, -af.max_speed_m_s, af.max_speed_m_s)
        vel_error = vel_sp - self.velocity_m_s
        self._vel_integral = np.clip(self._vel_integral + vel_error * dt_s, -2.0, 2.0)
        tilt_cmd = k.vel_xy_kp_deg * vel_error[:2] + k.vel_xy_ki_deg * self._vel_integral[:2]
        tilt_cmd += np.degrees(np.arctan(acc[:2] / G))
        tilt_cmd = np.clip(tilt_cmd, -af.max_tilt_deg, af.max_tilt_deg)
        self._tilt += (tilt_cmd - self._tilt) * min(1.0, dt_s / af.attitude_lag_s)
        units = (
            self.thrust_base_units
            + k.vel_z_kp_units * vel_error[2]
            + k.vel_z_ki_units * self._vel_integral[2]
        )
        self.thrust_units = float(np.clip(units, k.thrust_min_units, THRUST_UNITS_MAX))
        thrust_n = self.thrust_units * af.newtons_per_unit
        tilt = np.radians(self._tilt)
        return thrust_n * np.array(
            [math.sin(tilt[0]), math.sin(tilt[1]), math.cos(tilt[0]) * math.cos(tilt[1])]
        )

    def _touch_ground(self) -> None:
        if self.position_m[2] > self.ground_z_m:
            return
        if self.velocity_m_s[2] < -HARD_LANDING_M_S:
            # A fall, not a landing: the supervisor reads it as a tumble.
            self._tumbled_until_s = self.t_s + TUMBLED_FOR_S
            self._stop_plan()
        self.position_m[2] = self.ground_z_m
        self.velocity_m_s[:] = 0.0
        self._tilt[:] = 0.0

    # --- what the logs read ----------------------------------------------------------------------

    def hover_thrust_units(self) -> float:
        return self.airframe.mass_kg * G / self.airframe.newtons_per_unit
