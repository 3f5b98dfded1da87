"""Every actor of the system, once. The CLI's `actor` commands, `up` and `demo`, the supervisor,
replay's --replace and the key module all take their lists from here."""

from __future__ import annotations

import argparse
import importlib
import re
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from llmdrone.schemas.pad import PadFileError, PadLayout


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
    instances: bool = False
    """May run more than once on a site, each copy under a name of its own (`camera-oblique`)."""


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
        instances=True,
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
        "llmdrone.recorder.view",
        "serves a live Foxglove view of the build on ws://127.0.0.1:8765, the recording's views",
        takes_grid=True,
        in_sim_deployment=False,
    ),
)
ACTORS = {entry.name: entry for entry in REGISTRY}
NAMES = tuple(ACTORS)
SIM_DEPLOYMENT = tuple(entry.name for entry in REGISTRY if entry.in_sim_deployment)
DEFAULT_GRID = 10


INSTANCE = re.compile(r"[a-z0-9_]{1,32}")
"""An instance's own part of its name: it becomes part of a key expression, a file name and a
certificate's role, so it is kept plain."""


class ActorNameError(ValueError):
    pass


def kind_of(name: str) -> str:
    """The registry's actor that a running actor's name is of: `camera-oblique` is a camera."""
    return name.split("-", 1)[0]


def instance_of(name: str) -> str:
    """The instance part of a running actor's name: `oblique` of `camera-oblique`; "" for none."""
    return name.partition("-")[2]


def check_name(name: str) -> ActorEntry:
    """The registry entry of a running actor's name (`vision`, or `camera-oblique` for an actor
    that may run more than once), or an error that says what is wrong with it."""
    kind, instance = kind_of(name), instance_of(name)
    if kind not in ACTORS:
        raise ActorNameError(f"unknown actor {name!r}; known: {', '.join(NAMES)}")
    entry = ACTORS[kind]
    if "-" in name and not entry.instances:
        many = ", ".join(e.name for e in REGISTRY if e.instances)
        raise ActorNameError(
            f"{name!r}: only {many} may run more than once on a site, so {kind} has no instances"
        )
    if "-" in name and not INSTANCE.fullmatch(instance):
        raise ActorNameError(
            f"{name!r}: an instance's name after {kind}- is 1 to 32 of a-z, 0-9 and _, not {instance!r}"
        )
    return entry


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


def pad_layout(args: argparse.Namespace) -> PadLayout:
    """The pad of an actor's arguments: the pad file if one is given, with --grid's cells."""
    try:
        return PadLayout.load(args.pad, cells=args.grid)
    except PadFileError as exc:
        raise SystemExit(f"{exc}") from None
