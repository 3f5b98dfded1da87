"""The sim actor: the physical world. It publishes camera frames exactly as the camera actor does,
flies the simulated drone on command, and publishes ground truth on its own key for scoring.
"""

from __future__ import annotations

import argparse

from llmdrone.actors.registry import add_grid_argument
from llmdrone.actors.runtime import Actor
from llmdrone.schemas.messages import Cell


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    parser.add_argument("--fps", type=float, default=5.0, help="camera frames per second (default 5)")
    parser.add_argument("--width", type=int, default=640, help="camera image width in pixels")
    parser.add_argument("--height", type=int, default=480, help="camera image height in pixels")
    parser.add_argument(
        "--speed", type=float, default=1.0, help="sim seconds per wall-clock second (default 1)"
    )
    parser.add_argument(
        "--misplace",
        type=int,
        default=0,
        metavar="N",
        help="drop the Nth block (counting from 1) in the wrong cell; 0 never misplaces (default)",
    )
    parser.add_argument(
        "--misplace-by",
        type=parse_offset,
        default=None,
        metavar="DX,DY",
        help="how many cells to miss by; by default one cell in a direction chosen by --seed",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed for the misplacement direction")


def parse_offset(text: str) -> Cell:
    try:
        dx, dy = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected DX,DY in whole cells, got {text!r}") from None
    if (dx, dy) == (0, 0):
        raise argparse.ArgumentTypeError("a misplacement of 0,0 is no misplacement")
    return dx, dy


def run(actor: Actor, args: argparse.Namespace) -> None:
    # pybullet prints a banner when it loads, so it loads only when a sim really starts.
    from llmdrone.sim.engine import Sim

    Sim(actor, args).start()
    actor.run_until_stopped()
