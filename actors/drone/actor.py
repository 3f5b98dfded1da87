"""The drone actor's options and its run loop."""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

from llmdrone.actors.drone.cflink import CflibLink
from llmdrone.actors.drone.link import LinkError, PreflightError
from llmdrone.actors.drone.mission import Drone
from llmdrone.actors.drone.profile import PROFILES, FlightProfile, ProfileError
from llmdrone.actors.drone.record import FlightRecord
from llmdrone.actors.registry import add_grid_argument, add_magnet_argument, pad_layout
from llmdrone.actors.runtime import Actor, state_dir
from llmdrone.schemas import keys
from llmdrone.schemas.messages import DroneState, EmergencyStop, EmergencyStopped

DEFAULT_URI = "udp://127.0.0.1:19850"
STATE_HZ = 10.0
RECONNECT_S = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    add_link_arguments(parser)


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """The vehicle and how to reach it: the drone actor's and `drone check`'s."""
    parser.add_argument(
        "--uri",
        default=DEFAULT_URI,
        help=f"the Crazyflie to fly, as cflib names it: {DEFAULT_URI} is the sim's first drone, "
        "radio://0/80/2M/E7E7E7E7E7 a real one through a Crazyradio (default %(default)s)",
    )
    parser.add_argument(
        "--profile",
        default="paper",
        help=f"flight profile: {', '.join(PROFILES)}, or a TOML file like deploy/flight.toml (default paper)",
    )
    add_magnet_argument(parser)
    parser.add_argument(
        "--connect-timeout",
        type=float,
        default=5.0,
        help="seconds to wait for the Crazyflie to answer at all (default 5)",
    )
    parser.add_argument(
        "--download-timeout",
        type=float,
        default=60.0,
        help="seconds, once it answers, for a first connect to download its log and param tables "
        "and param values: several over a Crazyradio; later connects read the tables from the "
        "cache (default 60)",
    )


def profile_of(name: str) -> FlightProfile:
    if name in PROFILES:
        return PROFILES[name]
    try:
        return FlightProfile.load(Path(name))
    except ProfileError as exc:
        raise SystemExit(f"drone: {exc}") from None


def link_of(args: argparse.Namespace, site: str) -> CflibLink:
    """The link that add_link_arguments describe, with the site's cache of the firmware's tables."""
    link = CflibLink(
        args.uri,
        state_dir(site) / "cflib-cache",
        connect_timeout_s=args.connect_timeout,
        download_timeout_s=args.download_timeout,
    )
    if args.magnet == "switchable":
        link.needed_params.append("magnet.active")
    return link


def run(actor: Actor, args: argparse.Namespace) -> None:
    layout = pad_layout(args)
    record = FlightRecord(state_dir(actor.site) / "drone.sqlite")
    link = link_of(args, actor.site)
    drone = Drone(actor, link, layout, record, profile_of(args.profile), args.magnet)
    drone.settle_record()
    actor.serve(keys.DRONE_PLACE, drone.place)
    actor.serve(keys.DRONE_REFILL, drone.refill)

    def stop(request: EmergencyStop) -> EmergencyStopped:
        try:
            return EmergencyStopped(stopped=True, detail=drone.emergency_stop())
        except LinkError as exc:
            return EmergencyStopped(stopped=False, detail=str(exc))

    actor.serve(keys.DRONE_STOP, stop)
    threading.Thread(target=_watch, args=(actor, drone), name="drone-watch", daemon=True).start()
    actor.log("info", f"drone ready: flies {args.uri}")
    actor.run_until_stopped()
    drone.shutdown()


def _watch(actor: Actor, drone: Drone) -> None:
    """Keeps the link up, streams the vehicle's state on the bus, and lands when idle."""
    link = drone.link
    last_try = 0.0
    said = ""
    while actor.sleep(1 / STATE_HZ):
        if not link.connected() and time.monotonic() - last_try > RECONNECT_S:
            last_try = time.monotonic()
            try:
                drone.ready()
                actor.log("info", f"connected to the Crazyflie at {link.uri}")
                said = ""
            except (LinkError, PreflightError) as exc:
                if str(exc) != said:
                    actor.log("warning", str(exc))
                    said = str(exc)
        up = link.connected()
        s = link.state()
        actor.publish(
            keys.DRONE_STATE,
            DroneState(
                stamp_ns=time.time_ns(),
                uri=link.uri,
                connected=up,
                position_m=s.position_m,
                yaw_deg=s.yaw_deg,
                battery_v=s.battery_v,
                battery_low=s.battery_low,
                flying=s.flying,
                link_latency_ms=s.latency_ms,
            ),
        )
        if up:
            drone.land_if_idle()
