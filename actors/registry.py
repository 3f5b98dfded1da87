"""Every actor of the system, once. The CLI's `actor` commands, `up` and `demo`, the supervisor,
replay's --replace and the key module all take their lists from here."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from llmdrone.schemas.actors import MANY, kind_of
from llmdrone.schemas.actors import check_name as check_actor_name
from llmdrone.schemas.pad import PadFileError, PadLayout, PadPlacement


@dataclass(frozen=True)
class ActorEntry:
    name: str
    module: str
    """Holds the actor's add_arguments and run (see the package docstring of actors/)."""
    help: str
    takes_grid: bool
    """Takes the pad's size as --grid; `up` passes its own."""
    in_sim_deployment: bool
    """Started by `up` and `demo` on one host by default."""

    @property
    def instances(self) -> bool:
        """May run more than once on a site, each copy under a name of its own."""
        return self.name in MANY


REGISTRY: tuple[ActorEntry, ...] = (
    ActorEntry(
        "sim",
        "llmdrone.sim.actor",
        "the pybullet world: stands in for the camera and the physical drone",
        takes_grid=True,
        in_sim_deployment=True,
    ),
    ActorEntry(
        "camera",
        "llmdrone.actors.camera",
        "publishes frames from an OpenCV device, a stream URL or a video file, with its calibration",
        takes_grid=False,
        in_sim_deployment=False,
    ),
    ActorEntry(
        "vision",
        "llmdrone.actors.vision",
        "finds the pad by its AprilTags and reports where each block landed",
        takes_grid=True,
        in_sim_deployment=True,
    ),
    ActorEntry(
        "planner",
        "llmdrone.actors.planner.actor",
        "plans designs with an LLM or offline, and runs the build loop",
        takes_grid=True,
        in_sim_deployment=True,
    ),
    ActorEntry(
        "coordsync",
        "llmdrone.actors.coordsync",
        "turns pad cells into world coordinates for the drone",
        takes_grid=True,
        in_sim_deployment=True,
    ),
    ActorEntry(
        "drone",
        "llmdrone.actors.drone",
        "flies a Crazyflie, real or simulated, through cflib: pickups and drop-offs",
        takes_grid=True,
        in_sim_deployment=True,
    ),
    ActorEntry(
        "recorder",
        "llmdrone.recorder.actor",
        "writes every message to an MCAP file",
        takes_grid=True,
        in_sim_deployment=True,
    ),
    ActorEntry(
        "view",
        "llmdrone.view.actor",
        "serves a live Foxglove view of the build on ws://127.0.0.1:8765, the recording's views",
        takes_grid=True,
        in_sim_deployment=False,
    ),
)
ACTORS = {entry.name: entry for entry in REGISTRY}
NAMES = tuple(ACTORS)
"""schemas/actors.py's names, in its order (tests/test_registry.py checks)."""
SIM_DEPLOYMENT = tuple(entry.name for entry in REGISTRY if entry.in_sim_deployment)
DEFAULT_GRID = 10


def check_name(name: str) -> ActorEntry:
    """The registry entry of a running actor's name, or an ActorNameError that says what is
    wrong with it."""
    return ACTORS[check_actor_name(name)]


def load(name: str) -> ModuleType:
    return importlib.import_module(ACTORS[kind_of(name)].module)


def add_grid_argument(parser: argparse.ArgumentParser, default: int = DEFAULT_GRID) -> None:
    """The pad's size and shape, declared the same way by every actor that takes it, and by `up`."""
    parser.add_argument(
        "--grid",
        type=int,
        default=default,
        metavar="N",
        help=f"cells per side of the pad (default {default})",
    )
    parser.add_argument(
        "--pad",
        type=Path,
        default=None,
        metavar="FILE",
        help="a pad file (TOML) for a pad other than the paper's: cell pitch, block size, tags, "
        "supply slots, home; see deploy/pad.toml. --grid sets its number of cells",
    )


def add_magnet_argument(parser: Any) -> None:
    """The drone's magnet, declared once for the drone, the sim and `up`, which tells both."""
    parser.add_argument(
        "--magnet",
        choices=["passive", "switchable"],
        default="passive",
        help="the drone's magnet: passive, as in the paper (the pad's magnets pull a block off it), or "
        "switchable through the param magnet.active; the sim and the drone must agree, and `up` tells "
        "both (default passive)",
    )


class OldSpelling(argparse.Action):
    """An option whose first flag is its name and whose others are old spellings, kept for one
    release: using one works, and says on stderr which flag to use instead."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        name = self.option_strings[0]
        if option_string is not None and option_string != name:
            print(
                f"{parser.prog}: {option_string} goes in the next release: give {name} instead",
                file=sys.stderr,
            )
        setattr(namespace, self.dest, values)


def parse_pad_pose(text: str) -> PadPlacement:
    """`--pad-pose`, where the pad lies in the world, for argparse."""
    try:
        return PadPlacement.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def pad_layout(args: argparse.Namespace) -> PadLayout:
    """The pad of an actor's arguments: the pad file if one is given, with --grid's cells."""
    try:
        return PadLayout.load(args.pad, cells=args.grid)
    except PadFileError as exc:
        raise SystemExit(f"{exc}") from None
