"""The coordsync actor: turns pad cells into world points and hands them to the drone.

This is the hardcoded method: the pad's pose in the world is known (``--pad-origin``), so a cell's
world point is the pad origin plus the cell's centre. Placing a block takes a whole flight, so the
reply to a place request comes when the drone is done.
"""

from __future__ import annotations

import argparse

from llmdrone.actors.registry import add_grid_argument
from llmdrone.actors.runtime import Actor, Bus, QueryError
from llmdrone.schemas import keys
from llmdrone.schemas.messages import Cell, DroneTarget, PlaceRequest, PlaceResult, Vec3
from llmdrone.schemas.pad import PadLayout

PLACE_TIMEOUT_S = 120.0


def cell_to_world(layout: PadLayout, cell: Cell, pad_origin_m: Vec3 = (0.0, 0.0, 0.0)) -> Vec3:
    """The world point at the centre of a cell, on the pad's surface."""
    x, y = layout.cell_centre_m(cell)
    ox, oy, oz = pad_origin_m
    return (ox + x, oy + y, oz)


class CoordSync:
    def __init__(self, actor: Bus, layout: PadLayout, pad_origin_m: Vec3) -> None:
        self.actor = actor
        self.layout = layout
        self.pad_origin_m = pad_origin_m

    def place(self, request: PlaceRequest) -> PlaceResult:
        if not self.layout.contains(request.cell):
            n = self.layout.cells
            return self._fail(request, f"cell {request.cell} is off the {n}x{n} pad")
        target = DroneTarget(
            build_id=request.build_id,
            action_id=request.action_id,
            drop_m=cell_to_world(self.layout, request.cell, self.pad_origin_m),
        )
        try:
            return self.actor.query(keys.DRONE_PLACE, target, timeout_s=PLACE_TIMEOUT_S)
        except QueryError as exc:
            return self._fail(request, str(exc))

    def _fail(self, request: PlaceRequest, error: str) -> PlaceResult:
        self.actor.log("error", f"cannot place action {request.action_id}: {error}")
        return PlaceResult(build_id=request.build_id, action_id=request.action_id, ok=False, error=error)


def parse_point(text: str) -> Vec3:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from None
    return x, y, z


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    parser.add_argument(
        "--pad-origin",
        type=parse_point,
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="world position of the pad's bottom-left grid corner, metres (default 0,0,0)",
    )


def run(actor: Actor, args: argparse.Namespace) -> None:
    actor.serve(keys.COORDSYNC_PLACE, CoordSync(actor, PadLayout(cells=args.grid), args.pad_origin).place)
    actor.log("info", "coordsync ready")
    actor.run_until_stopped()
