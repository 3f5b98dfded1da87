"""The Crazyflie models the sim flies (`--vehicle cf21|cf21bl`), with their firmware's defaults.

From crazyflie-firmware 2026.08: the thrust base (PID_VEL_THRUST_BASE), the battery's low and
critical voltages, and the Brushless's mass from platform_defaults_cf2.h and
platform_defaults_cf21bl.h; arming (CONFIG_MOTORS_REQUIRE_ARMING, in the Brushless's defconfig;
a Crazyflie 2.1 arms itself) from supervisor.c; the device type strings from platform_cf2.c and
platform_cf21bl.c. Capacities from Bitcraze's product pages (250 mAh for the 2.1, 350 mAh for the
Brushless's battery). The resting heights are ours: where the Lighthouse deck sits above the floor
on each airframe's feet.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Model:
    name: str
    device_type: str
    """What the firmware's platform service names it (cflib's get_device_type)."""
    device_type_name: str
    mass_kg: float
    """Flying as shipped with a Lighthouse deck: what its thrust base holds."""
    thrust_base: float
    """posCtlPid.thrustBase: the thrust the position controller hovers from."""
    requires_arming: bool
    low_v: float
    critical_v: float
    """Below this for low_for_s while on a low battery, the firmware shuts the system down."""
    capacity_ah: float
    rest_height_m: float
    """Where the Lighthouse deck, the estimate's reference point, sits above the floor when landed."""
    low_for_s: float = 5.0
    """DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC, for low and critical alike."""


MODELS = {
    "cf21": Model(
        name="cf21",
        device_type="CF21",
        device_type_name="Crazyflie 2.1",
        mass_kg=0.0297,
        thrust_base=36000.0,
        requires_arming=False,
        low_v=3.2,
        critical_v=3.0,
        capacity_ah=0.25,
        rest_height_m=0.03,
    ),
    "cf21bl": Model(
        name="cf21bl",
        device_type="C21B",
        device_type_name="Crazyflie 2.1 Brushless",
        mass_kg=0.0393,
        thrust_base=30000.0,
        requires_arming=True,
        low_v=3.35,
        critical_v=3.0,
        capacity_ah=0.35,
        rest_height_m=0.035,
    ),
}
DEFAULT_MODEL = "cf21"
