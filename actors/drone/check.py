"""`llmdrone drone check`: a preflight of a Crazyflie, real or simulated, before a build.

It connects as the drone actor does (so the drone actor must not hold the link), leaves out the
actor's own preflight, and reports what a build depends on. Each problem it finds is one a build
would fail on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from llmdrone.actors.drone.cflink import (
    CAN_FLY_BIT,
    CRASHED_BIT,
    LIGHTHOUSE_OK,
    LOCKED_BIT,
    LOW_POWER,
    MAX_FLIGHT_VARIANCE,
    CflibLink,
)
from llmdrone.actors.drone.profile import FlightProfile

SUPERVISOR_BITS = (
    "can be armed",
    "armed",
    "arms itself",
    "can fly",
    "flying",
    "tumbled",
    "locked",
    "crashed",
    "high-level commander active",
    "trajectory finished",
    "high-level commander disabled",
)
"""supervisor.info's bits in order, as the firmware's supervisor.c sets them."""


@dataclass
class Report:
    fields: list[tuple[str, str]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    def add(self, name: str, value: str) -> None:
        self.fields.append((name, value))


def check_vehicle(link: CflibLink, profile: FlightProfile) -> Report:
    """What the connected vehicle reports, and what would stop a build."""
    report = Report()
    device, firmware = link.platform_text(2), link.platform_text(1)
    report.add("model", device or "(no answer)")
    report.add("firmware", firmware or "(no answer)")
    t = link.telemetry()
    volts, low = t.get("pm.vbat", 0.0), int(t.get("pm.state", 0)) == LOW_POWER
    report.add("battery", f"{volts:.2f} V" + (", low (the firmware's low-power state)" if low else ""))
    if low or volts < profile.min_takeoff_v:
        report.problems.append(
            f"the battery is at {volts:.2f} V, under the {profile.min_takeoff_v:.2f} V a take-off "
            "needs: charge it"
        )
    decks = [name for name in link.params_named("deck") if link.get_param(name) == 1]
    report.add("decks", ", ".join(name.removeprefix("deck.") for name in decks) or "none")
    if "deck.bcLighthouse4" not in decks:
        report.problems.append("no Lighthouse deck: the drone flies by Lighthouse positioning")
    status = int(t.get("lighthouse.status", 0))
    report.add(
        "lighthouse", f"status {status}" + (" (base stations in view)" if status == LIGHTHOUSE_OK else "")
    )
    if status != LIGHTHOUSE_OK:
        report.problems.append(
            "the Lighthouse deck sees no base station: check that they are on and calibrated"
        )
    variance = max(t.get(f"kalman.varP{axis}", 0.0) for axis in "XYZ")
    report.add("position variance", f"{variance:.2g} m^2 (largest of x, y, z)")
    if variance > MAX_FLIGHT_VARIANCE:
        report.problems.append(f"the position estimate is unsettled (variance {variance:.2g} m^2)")
    bits = int(t.get("supervisor.info", 0))
    states = [name for i, name in enumerate(SUPERVISOR_BITS) if bits >> i & 1]
    report.add("supervisor", ", ".join(states) or "nothing set")
    if bits >> LOCKED_BIT & 1:
        report.problems.append("the supervisor has locked the vehicle: reboot it")
    if bits >> CRASHED_BIT & 1:
        report.problems.append(
            "the supervisor reads a crash: set the vehicle upright; the drone asks to recover"
        )
    if not bits >> CAN_FLY_BIT & 1 and not bits & 1 and not bits >> LOCKED_BIT & 1:
        report.problems.append("the supervisor can neither fly nor arm the vehicle: is it upright and still?")
    missing = [name for name in link.needed_params if not link.has_param(name)]
    if not missing:
        report.add("thrust base", f"{link.get_param('posCtlPid.thrustBase'):.0f}")
        report.add("mass", f"{1000 * link.get_param('ctrlMel.mass'):.1f} g")
    report.add(
        "params",
        "all there: " + ", ".join(link.needed_params) if not missing else "missing " + ", ".join(missing),
    )
    if missing:
        report.problems.append(f"the firmware has no {', '.join(missing)}")
    state = link.state()
    report.add("link", f"connected in {link.connect_s:.1f} s, round trip {state.latency_ms:.1f} ms")
    return report
