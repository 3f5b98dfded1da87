"""What the drone actor needs of a vehicle. CflibLink flies a Crazyflie, real or simulated, through
cflib; the tests' FakeDroneLink stands in for one in memory."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from llmdrone.errors import LlmDroneError
from llmdrone.schemas.messages import Vec3


class LinkError(LlmDroneError):
    """The vehicle cannot be reached, or stopped answering."""


class PreflightError(LlmDroneError):
    """The vehicle answers but must not fly: no positioning, a flat battery, not armed."""


class BatteryLow(PreflightError):
    """The battery is too low to fly on: the vehicle waits on the ground for a fresh one."""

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


class DroneLink(Protocol):
    uri: str

    def connect(self) -> None:
        """Connect (bounded in time) and run the pre-flight checks; nothing if connected."""
        ...

    def connected(self) -> bool: ...

    def takeoff(self, height_m: float, duration_s: float) -> None: ...

    def go_to(self, point_m: Vec3, duration_s: float, tolerance_m: float, settle_s: float) -> Vec3:
        """Fly to a point, wait until within tolerance (or settle_s is up); the estimate there."""
        ...

    def land(self, duration_s: float) -> None: ...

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

    def close(self) -> None: ...
