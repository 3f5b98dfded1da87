"""How the simulated Crazyflie flies: the high-level commander's planner, the firmware's cascaded
position controller, a Lighthouse position estimate with its errors, and the battery.

Where each number comes from:

- Body 27 g and 15 g of recommended payload: the Crazyflie 2.1 datasheet (Bitcraze). Lighthouse
  deck 2.7 g: its product page (Bitcraze).
- Hover thrust 36000 of 65535 for 29 g (thrust never below 20000 in flight), position P gain 2.0,
  velocity PI gains 25 and 1 (x, y, in
  degrees of tilt per m/s) and 25 and 15 (z, in thousands of thrust units per m/s), tilt limit
  20 degrees, velocity limit 1 m/s: the firmware's platform_defaults_cf2.h and
  position_controller_pid.c. The firmware's small position I term in z (0.5) is left out: with
  the velocity I term it makes a slow mode that holds a drone below its setpoint for seconds
  after its thrust base changes. With these the closed loop rings at about 0.47 Hz with a damping
  ratio of about 0.73 in x and y, so the drone overshoots a step a little and settles in about
  two seconds.
- Battery: 250 mAh, about 7 minutes of hover (datasheet), so about 2.1 A in hover. Low battery
  below 3.2 V for 5 s, critical at 3.0 V: platform_defaults_cf2.h and pm_stm32f4.c. The
  open-circuit curve and the 80 mOhm internal resistance are ours, typical of a small 1S LiPo.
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

G = 9.81
THRUST_UNITS_MAX = 65535
BOOT_S = 2.0
"""From power-on to a radio that answers; our estimate of a Crazyflie 2.1's bootloader wait."""


@dataclass(frozen=True)
class Airframe:
    body_kg: float = 0.027
    deck_kg: float = 0.0027
    payload_limit_kg: float = 0.015
    max_tilt_deg: float = 20.0
    max_speed_m_s: float = 1.0
    attitude_lag_s: float = 0.06

    @property
    def mass_kg(self) -> float:
        return self.body_kg + self.deck_kg

    @property
    def newtons_per_unit(self) -> float:
        """From the firmware's hover base: 36000 units hold 29 g."""
        return 0.029 * G / 36000.0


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
    low_for_s: float = 5.0
    charge: float = 1.0
    """State of charge, 0 to 1."""
    current_a: float = 0.0
    _low_since_s: float | None = None
    low: bool = False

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
class Supervisor:
    armed: bool = False
    crashed: bool = False

    def bitfield(self, vehicle: Vehicle) -> int:
        """The firmware supervisor's state bits, as cflib's Supervisor decodes them."""
        can_be_armed = not self.crashed and vehicle.lighthouse_status == 2
        bits = [
            can_be_armed,
            self.armed,
            False,
            self.armed and not self.crashed,
            vehicle.flying,
            False,
            False,
            self.crashed,
            vehicle.segment is not None,
            vehicle.segment is None or vehicle.segment.done(vehicle.t_s),
            False,
        ]
        return sum(1 << i for i, bit in enumerate(bits) if bit)


@dataclass
class Vehicle:
    """One Crazyflie: its true state, what its firmware believes, and the commands it takes.

    The CRTP thread gives commands and reads logs while the sim thread steps, so every public
    method takes the lock."""

    position_m: np.ndarray
    errors: Errors = field(default_factory=Errors)
    rng: random.Random = field(default_factory=random.Random)
    airframe: Airframe = field(default_factory=Airframe)
    gains: Gains = field(default_factory=Gains)
    battery: Battery = field(default_factory=Battery)
    supervisor: Supervisor = field(default_factory=Supervisor)
    t_s: float = 0.0
    yaw_rad: float = 0.0
    thrust_units: float = 0.0
    thrust_base_units: float = 36000.0
    """The firmware's posCtlPid.thrustBase: the thrust it expects to hover with. A pilot who adds
    weight raises it (the firmware's own comment says so); otherwise the drone sags until its
    integrators catch up."""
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

    def __post_init__(self) -> None:
        self.lock = threading.RLock()
        self.position_m = np.asarray(self.position_m, float)
        self.velocity_m_s = np.zeros(3)
        self._tilt = np.zeros(2)
        self._vel_integral = np.zeros(3)
        self._bias = np.zeros(3)
        self._noise = _Wander(self.errors.estimate_noise_m, self.errors.estimate_noise_tau_s, self.rng)
        self._gust = _Wander(self.errors.gust_n, self.errors.gust_tau_s, self.rng, axes=2)
        self._reset_at_s = -1e9
        self.ground_z_m = float(self.position_m[2])

    # --- what the firmware believes --------------------------------------------------------------

    @property
    def estimate_m(self) -> np.ndarray:
        return self.position_m + self._bias + self._noise.value + self.scripted_offset_m

    @property
    def lighthouse_status(self) -> int:
        return 2 if self.errors.lighthouse else 0

    def position_variance(self) -> float:
        """The Kalman filter's position variance: large after a reset, settling as sweeps come in."""
        if not self.errors.lighthouse:
            return 100.0
        since = self.t_s - self._reset_at_s
        return 1e-5 + math.exp(-since / 0.2)

    @property
    def flying(self) -> bool:
        return self.motors_on and self.position_m[2] > self.ground_z_m + 0.01

    @property
    def on_air(self) -> bool:
        return self.t_s >= self.on_air_from_s

    # --- commands (from CRTP) --------------------------------------------------------------------

    def reset_estimator(self) -> None:
        with self.lock:
            self._reset_at_s = self.t_s

    def arm(self, on: bool) -> bool:
        with self.lock:
            if on and (self.supervisor.crashed or self.lighthouse_status != 2):
                return False
            if not on and self.flying:
                return False
            self.supervisor.armed = on
            return True

    def recover(self) -> bool:
        with self.lock:
            if self.flying:
                return False
            self.supervisor.crashed = False
            return True

    def takeoff(self, height_m: float, yaw_rad: float | None, duration_s: float) -> None:
        with self.lock:
            if not self.supervisor.armed or self.supervisor.crashed or duration_s <= 0:
                return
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
            if not self.motors_on or duration_s <= 0:
                return
            start = self._current_setpoint()
            end = start.copy()
            end[2] = height_m
            if yaw_rad is not None:
                end[3] = yaw_rad
            self._start(start, end, duration_s, then_stop=True)

    def go_to(
        self, target: tuple[float, float, float, float], duration_s: float, *, relative: bool, linear: bool
    ) -> None:
        with self.lock:
            if not self.motors_on or duration_s <= 0:
                return
            start = self._current_setpoint()
            end = np.asarray(target, float) + (start if relative else 0.0)
            self._start(start, end, duration_s, linear=linear)

    def stop(self) -> None:
        """The high-level commander's stop: the motors turn off, wherever the drone is."""
        with self.lock:
            self.segment = None
            self.hold = None
            self.motors_on = False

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
        """A fresh battery, put in by hand: the vehicle powers off and boots again, disarmed,
        with its estimator restarted and its params at their defaults."""
        with self.lock:
            self.battery = Battery(capacity_ah=self.battery.capacity_ah)
            self.supervisor = Supervisor()
            self.thrust_base_units = Vehicle.thrust_base_units
            self.motors_on, self.segment, self.hold = False, None, None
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
        if self.velocity_m_s[2] < -0.8:
            # A fall, not a landing: the firmware's supervisor would lock the motors.
            self.supervisor.crashed = True
            self.motors_on, self.segment, self.hold = False, None, None
        self.position_m[2] = self.ground_z_m
        self.velocity_m_s[:] = 0.0
        self._tilt[:] = 0.0

    # --- what the logs read ----------------------------------------------------------------------

    def hover_thrust_units(self) -> float:
        return self.airframe.mass_kg * G / self.airframe.newtons_per_unit
