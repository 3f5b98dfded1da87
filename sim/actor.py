"""The sim actor: the physical world. It serves a simulated Crazyflie over CRTP/UDP for each drone,
exactly as cflib meets a real one, publishes camera frames exactly as the camera actor does, and
publishes ground truth on its own key for scoring.
"""

from __future__ import annotations

import argparse

from llmdrone.actors.registry import add_grid_argument, add_magnet_argument, pad_layout, parse_pad_pose
from llmdrone.actors.runtime import Actor
from llmdrone.schemas.messages import Cell
from llmdrone.schemas.pad import PadPlacement
from llmdrone.sim.crtp import DEFAULT_LINK, FIRST_PORT, LINKS
from llmdrone.sim.models import DEFAULT_MODEL, MODELS
from llmdrone.sim.presets import DEFAULT_PRESET, PRESETS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    crazyflie = parser.add_argument_group("the simulated Crazyflies")
    crazyflie.add_argument("--drones", type=int, default=1, help="how many drones (default 1)")
    crazyflie.add_argument(
        "--vehicle",
        choices=sorted(MODELS),
        default=DEFAULT_MODEL,
        help="the Crazyflie model, with its firmware's defaults: cf21, a Crazyflie 2.1, which arms "
        "itself, or cf21bl, a 2.1 Brushless, which must be armed before each take-off "
        f"(default {DEFAULT_MODEL})",
    )
    crazyflie.add_argument(
        "--link",
        choices=sorted(LINKS),
        default=DEFAULT_LINK,
        help="how the radio delays CRTP: ideal (not at all), radio (a Crazyradio's round trip and "
        f"rate), lossy (a radio that resends a fifth of its tries) (default {DEFAULT_LINK})",
    )
    crazyflie.add_argument(
        "--crtp-host",
        default="127.0.0.1",
        help="address the Crazyflies answer CRTP on (default 127.0.0.1; 0.0.0.0 for other hosts)",
    )
    crazyflie.add_argument(
        "--crtp-port",
        type=int,
        default=FIRST_PORT,
        help=f"UDP port of the first drone; the others take the next ones (default {FIRST_PORT}, "
        "where cflib's scan looks)",
    )
    add_magnet_argument(crazyflie)
    crazyflie.add_argument(
        "--battery",
        type=float,
        default=1.0,
        metavar="CHARGE",
        help="state of charge at start, 0 to 1 (default 1)",
    )
    crazyflie.add_argument(
        "--battery-mah",
        type=float,
        default=None,
        help="battery capacity (default the model's: 250 mAh for a 2.1, which hovers about 7 "
        "minutes, 350 for a Brushless)",
    )
    crazyflie.add_argument(
        "--lose-lighthouse",
        type=float,
        default=None,
        metavar="SECONDS",
        help="the base stations go out of the drones' view this many sim seconds after the start: "
        "a fault, to test what the drone does in flight (default never)",
    )
    crazyflie.add_argument(
        "--battery-swap",
        type=float,
        default=20.0,
        metavar="SECONDS",
        help="the sim's operator swaps the battery of a drone that has sat landed on a low one this "
        "long, in sim seconds; the vehicle reboots, as a real one does (default 20; 0: nobody does)",
    )
    parser.add_argument(
        "--pad-pose",
        type=parse_pad_pose,
        default=PadPlacement(),
        metavar="X,Y,YAW_DEG",
        help="where the printed pad (grid and corner tags) lies on the floor: its bottom-left grid "
        "corner at X,Y metres, turned YAW_DEG about z, as coordsync's --pad-pose; the supply, home, "
        "tray and origin tag stay put (default 0,0,0)",
    )
    world = parser.add_argument_group("errors")
    world.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=DEFAULT_PRESET,
        help=f"the physical errors: estimate noise and bias, gusts (default {DEFAULT_PRESET})",
    )
    world.add_argument("--seed", type=int, default=0, help="seed of every random error")
    world.add_argument(
        "--misplace",
        type=int,
        default=0,
        metavar="N",
        help="scripted: fly the Nth block (counting from 1) to the wrong cell; 0 never (default)",
    )
    world.add_argument(
        "--misplace-by",
        type=parse_offset,
        default=None,
        metavar="DX,DY",
        help="how many cells --misplace misses by (default 0,1)",
    )
    world.add_argument(
        "--miss-pickup",
        type=int,
        default=0,
        metavar="N",
        help="scripted: the magnet fails to catch the block at the Nth pickup attempt; 0 never",
    )
    camera = parser.add_argument_group("the camera")
    camera.add_argument("--fps", type=float, default=30.0, help="frames per second; 0 for none (default 30)")
    camera.add_argument("--width", type=int, default=1280, help="image width in pixels (default 1280)")
    camera.add_argument("--height", type=int, default=720, help="image height in pixels (default 720)")
    camera.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality, 1 to 100 (default 90)")
    camera.add_argument("--light", type=float, default=0.6, help="ambient light, 0 to 1 (default 0.6)")
    camera.add_argument("--noise", type=float, default=0.0, help="sensor noise, grey levels (default 0)")
    camera.add_argument("--blur", type=float, default=0.0, help="blur, pixels of sigma (default 0)")
    camera.add_argument(
        "--oblique",
        type=parse_direction,
        metavar="AZIMUTH,ELEVATION",
        help="also render a second camera, named oblique, that looks at the pad's centre from this "
        "direction in degrees (azimuth from the pad's x axis, elevation above the pad, 10 to 80; "
        "0,45 looks from the side away from the supply); default none",
    )
    camera.add_argument(
        "--oblique-fps", type=float, default=5.0, help="the oblique camera's frames per second (default 5)"
    )
    parser.add_argument(
        "--speed", type=float, default=1.0, help="sim seconds per wall-clock second (default 1)"
    )


def parse_offset(text: str) -> Cell:
    try:
        dx, dy = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected DX,DY in whole cells, got {text!r}") from None
    if (dx, dy) == (0, 0):
        raise argparse.ArgumentTypeError("a misplacement of 0,0 is no misplacement")
    return dx, dy


def parse_direction(text: str) -> tuple[float, float]:
    try:
        azimuth, elevation = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected AZIMUTH,ELEVATION in degrees, got {text!r}") from None
    if not 10.0 <= elevation <= 80.0:
        raise argparse.ArgumentTypeError(f"the elevation is 10 to 80 degrees, not {elevation:g}")
    return azimuth, elevation


def run(actor: Actor, args: argparse.Namespace) -> None:
    if not 1 <= args.drones <= 10:
        raise SystemExit("sim: --drones takes 1 to 10, the ports that cflib scans")
    if args.pad_pose.z_m != 0.0:
        raise SystemExit("sim: the printed pad lies on the floor: --pad-pose takes X,Y,YAW_DEG here")
    # pybullet prints a banner when it loads, so it loads only when a sim really starts.
    from llmdrone.sim.engine import Sim

    try:
        sim = Sim(actor, args, pad_layout(args))
    except OSError as exc:
        raise SystemExit(f"sim: {exc}") from None
    sim.start()
    actor.run_until_stopped()
    sim.join()
