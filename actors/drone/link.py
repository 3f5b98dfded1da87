"""What the drone actor needs of a vehicle. CflibLink flies a Crazyflie, real or simulated, through
cflib; the tests' FakeDroneLink stands in for one in memory."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas.messages import Failure, Vec3


class LinkError(LlmDroneError):
    """The vehicle cannot be reached, or stopped answering."""

    failure = Failure.LINK_LOST


class PreflightError(LlmDroneError):
    """The vehicle answers but must not fly: no positioning, a flat battery, not armed."""

    failure = Failure.PREFLIGHT


class VehicleLocked(PreflightError):
    """The supervisor locked the vehicle (an emergency stop, a lost watchdog, a free fall): only
    a reboot frees it."""


class InFlightFault(LlmDroneError):
    """Something a flight cannot go on with: positioning lost, the fence left, a flat battery."""

    failure = Failure.FLIGHT_FAULT

    def __init__(self, message: str, land_in_place: bool) -> None:
        super().__init__(message)
        self.land_in_place = land_in_place
        """Without positioning the vehicle cannot fly anywhere: it comes straight down."""


class VehicleStopped(InFlightFault):
    """The supervisor stopped the motors in flight and locked the vehicle: an emergency stop, or
    its watchdog after the link was lost for a second."""

    def __init__(self, message: str) -> None:
        super().__init__(message, land_in_place=True)


class BatteryRanLow(InFlightFault):
    """The firmware says the battery is low in flight: the drone leaves its block in the tray,
    lands at home, and waits for a fresh one."""

    failure = Failure.BATTERY

    def __init__(self, message: str) -> None:
        super().__init__(message, land_in_place=False)


class BatteryLow(PreflightError):
    """The battery is too low to fly on: the vehicle waits on the ground for a fresh one."""

    failure = Failure.BATTERY

    @classmethod
    def at(cls, volts: float) -> BatteryLow:
        return cls(
            f"the battery is low ({volts:.2f} V): the drone stays on the ground at home; put in a "
            "fresh battery, and it flies on"
        )


@dataclass(frozen=True)
class VehicleState:
    position_m: Vec3
    """The vehicle's own estimate."""
    yaw_deg: float = 0.0
    battery_v: float = 0.0
    battery_low: bool = False
    flying: bool = False
    thrust: float = 0.0
    latency_ms: float = 0.0
    can_fly: bool = False
    """What the supervisor says: armed and in a state that takes off."""
    locked: bool = False
    """The supervisor locked the motors: only a reboot frees them."""


class DroneLink(Protocol):
    uri: str
    fence: Callable[[Vec3], bool]
    """Whether an estimate is inside the flight volume; checked in flight."""

    def connect(self) -> None:
        """Connect (bounded in time) and run the pre-flight checks; nothing if connected."""
        ...

    def connected(self) -> bool: ...

    def arm(self) -> None:
        """Make the vehicle ready to take off: recover a crash, arm, and wait for its supervisor
        to say it can fly; raise PreflightError (VehicleLocked) when it cannot."""
        ...

    def takeoff(self, height_m: float, duration_s: float) -> None: ...

    def go_to(
        self, point_m: Vec3, duration_s: float, tolerance_m: float, settle_s: float, yaw_deg: float = 0.0
    ) -> Vec3:
        """Fly to a point, turning to yaw_deg on the way, and wait until within tolerance (or
        settle_s is up); the estimate there."""
        ...

    def land(self, duration_s: float, height_m: float = 0.0) -> None:
        """Down to height_m, the reference point's height on the floor, then motors off."""
        ...

    def hover(self, seconds: float) -> None:
        """Hold where it is, for a swinging block to calm down."""
        ...

    def state(self) -> VehicleState: ...

    def mean_thrust(self, window_s: float) -> float:
        """The thrust averaged over the next window_s, in the firmware's units."""
        ...

    def set_param(self, name: str, value: float) -> None:
        """Write a firmware parameter, such as posCtlPid.thrustBase or magnet.active."""
        ...

    def get_param(self, name: str) -> float:
        """Read a firmware parameter; PreflightError when the firmware has none of that name."""
        ...

    def emergency_stop(self) -> None:
        """Stop the motors now, from any thread: the supervisor locks the vehicle."""
        ...

    def reboot(self) -> None:
        """Power-cycle the vehicle (its supervisor is locked), and connect again."""
        ...

    def close(self) -> None: ...
