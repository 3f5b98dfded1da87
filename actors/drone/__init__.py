"""The drone actor: flies pickups and drop-offs through cflib, the same code for the simulated
Crazyflie and a real one.

- actor.py: options and the run loop (reconnect, state on the bus, landing when idle)
- mission.py: one action: take the next block from the supply, leave it at a point
- cflink.py: the cflib link, with bounded connects and a telemetry watchdog
- profile.py: heights and speeds; record.py: what was flown, and the supply
"""

from llmdrone.actors.drone.actor import add_arguments, run

__all__ = ["add_arguments", "run"]
