"""How the drone flies a pickup and a drop-off: heights, speeds, tolerances, retries. One config,
deploy/flight.toml; `--profile fast` is what the demo and the tests fly.

The paper flies a Crazyflie 2.1 with the high-level commander: take off, go above the supply,
descend until the hanging magnet catches a block, climb, go above the target cell, descend until
the pad's magnet takes the block, climb, and land when done. Its code was not at hand here, so
these numbers are ours, in its shape: slow, low flight over a small pad.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from llmdrone.base.errors import LlmDroneError
from llmdrone.base.toml import load_toml


class ProfileError(LlmDroneError):
    pass


class FlightProfile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    cruise_z_m: float = 0.15
    """How high the drone flies between supply and pad, above any stack: every height here is
    of the airframe's underside, where the tether hangs, above the floor. The drone adds its
    resting height, measured before each take-off, to fly its reference point (the Lighthouse
    deck) there."""
    rest_height_m: float = 0.03
    """Where the Lighthouse deck sits above the floor, until the drone has measured it."""
    takeoff_s: float = 2.0
    land_s: float = 2.0
    transit_speed_m_s: float = 0.2
    """Mean speed of a go_to between supply and pad; the commander's path peaks at 2.2 times it."""
    vertical_speed_m_s: float = 0.1
    approach_m: float = 0.03
    """The last stretch of each descent, flown slowly."""
    approach_speed_m_s: float = 0.03
    pick_clearance_m: float = 0.001
    """How far above a block's top the hanging magnet aims; it catches within 6 mm."""
    drop_clearance_m: float = -0.004
    """Where a held block's bottom aims, from the pad (or the block below): a little past it, so
    that the pad's magnet, which takes a block within 3 mm, surely gets it."""
    touch_tolerance_m: float = 0.002
    """How close the last stretch of a descent must come."""
    touch_timeout_s: float = 1.0
    """How long to wait for it: a block taken by the pad's magnet makes the drone leap up."""
    waypoint_tolerance_m: float = 0.02
    """How close the drone must come to a point it only passes through, above the supply or a cell."""
    settle_tolerance_m: float = 0.005
    """How close it must come before the slow last stretch of a descent."""
    arrival_tolerance_m: float = 0.008
    """How far across from a slot or a cell the drone may be, once it has settled over it, and
    still come down; farther, it tries to settle again, then fails the action."""
    arrival_tries: int = 3
    settle_timeout_s: float = 3.0
    climb_timeout_s: float = 6.0
    """After a pickup: how long to wait for the drone, slowed by the block, to regain its height."""
    swing_settle_s: float = 1.5
    """How long to hover over the target before coming down, for the block to stop swinging."""
    hold_check_s: float = 0.4
    """How long the thrust is averaged over to tell whether a block hangs under the drone."""
    pickup_tries: int = 3
    pickup_slots: int = 2
    """Slots tried, pickup_tries each, before a pickup fails: a slot may have lost its block."""
    drop_tries: int = 2
    idle_land_s: float = 10.0
    """Land at home after this long with nothing to fly."""
    min_takeoff_v: float = 3.7
    min_duration_s: float = 1.0
    """No go_to shorter than this: a block on a 5 cm tether swings with a period of about 0.45 s,
    and a quicker move sets it swinging."""

    @classmethod
    def load(cls, path: Path) -> FlightProfile:
        return load_toml(path, cls, "the flight profile", ProfileError)

    def duration_s(self, distance_m: float, speed_m_s: float) -> float:
        return max(self.min_duration_s, distance_m / speed_m_s)


PROFILES = {
    "paper": FlightProfile(),
    "fast": FlightProfile(
        cruise_z_m=0.12,
        takeoff_s=1.0,
        land_s=1.0,
        transit_speed_m_s=0.3,
        vertical_speed_m_s=0.2,
        approach_m=0.02,
        approach_speed_m_s=0.06,
        settle_timeout_s=1.5,
        climb_timeout_s=4.0,
        touch_timeout_s=0.8,
        hold_check_s=0.3,
        swing_settle_s=1.0,
        idle_land_s=3.0,
        min_duration_s=0.8,
    ),
}
