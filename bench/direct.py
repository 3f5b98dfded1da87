"""A drone link that flies a sim vehicle in the same process, stepping the world as it waits, so a
benchmark runs hundreds of placements faster than real time. The drone actor never uses it: it
flies the sim through cflib over UDP, as it flies hardware."""

from __future__ import annotations

import math

import numpy as np

from llmdrone.actors.drone.link import PreflightError, VehicleState
from llmdrone.schemas.messages import Vec3
from llmdrone.sim.crazyflie import Crazyflie, Variable
from llmdrone.sim.world import PHYSICS_HZ, Drone, World, magnet_params


class DirectLink:
    uri = "direct://"

    def __init__(self, world: World, drone: Drone) -> None:
        self.fence = lambda point: True
        self.world = world
        self.drone = drone
        self.vehicle = drone.vehicle
        self.firmware = Crazyflie(drone.vehicle, magnet_params(drone))
        self._connected = False
        self._boots = drone.vehicle.boots

    def connect(self) -> None:
        while not self.vehicle.on_air:  # booting: cflib would try again until it answers
            self.world.step()
        self.vehicle.reset_estimator()
        self._connected = True
        self._boots = self.vehicle.boots

    def arm(self) -> None:
        v = self.vehicle
        v.recover()
        for _ in range(PHYSICS_HZ):
            if v.supervisor.can_fly:
                return
            v.arm(True)
            self.world.step()
        raise PreflightError(f"the simulated vehicle cannot fly: its supervisor is {v.supervisor.state.name}")

    def connected(self) -> bool:
        """Until the vehicle reboots, as a battery swap makes it."""
        return self._connected and self.vehicle.boots == self._boots

    def takeoff(self, height_m: float, duration_s: float) -> None:
        self.vehicle.takeoff(height_m, None, duration_s)
        self._run(duration_s)

    def go_to(
        self, point_m: Vec3, duration_s: float, tolerance_m: float, settle_s: float, yaw_deg: float = 0.0
    ) -> Vec3:
        self.vehicle.go_to((*point_m, math.radians(yaw_deg)), duration_s, relative=False, linear=False)
        self._run(duration_s)
        waited = 0.0
        while math.dist(self._estimate(), point_m) > tolerance_m and waited < settle_s:
            self._run(0.02)
            waited += 0.02
        return self._estimate()

    def hover(self, seconds: float) -> None:
        self._run(seconds)

    def land(self, duration_s: float, height_m: float = 0.0) -> None:
        self.vehicle.land(height_m, None, duration_s)
        self._run(duration_s + 0.3)
        self.vehicle.stop()

    def state(self) -> VehicleState:
        v = self.vehicle
        return VehicleState(
            position_m=self._estimate(),
            battery_v=v.battery.voltage,
            battery_low=v.battery.low,
            flying=v.flying,
            thrust=v.thrust_units,
            can_fly=v.supervisor.can_fly,
            locked=v.supervisor.state.name == "LOCKED",
        )

    def mean_thrust(self, window_s: float) -> float:
        samples = []
        for _ in range(max(1, round(window_s * PHYSICS_HZ))):
            self.world.step()
            samples.append(self.vehicle.thrust_units)
        return float(np.mean(samples))

    def set_param(self, name: str, value: float) -> None:
        write = self._param(name).write
        assert write is not None, f"{name} is read-only"
        write(value)

    def get_param(self, name: str) -> float:
        return self._param(name).read()

    def emergency_stop(self) -> None:
        self.vehicle.emergency_stop()

    def reboot(self) -> None:
        self.vehicle.reboot()
        self.connect()

    def _param(self, name: str) -> Variable:
        return next(v for v in self.firmware.param_toc.variables if v.full_name == name)

    def close(self) -> None:
        self._connected = False

    def _estimate(self) -> Vec3:
        x, y, z = self.vehicle.estimate_m
        return (float(x), float(y), float(z))

    def _run(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds * PHYSICS_HZ))):
            self.world.step()
