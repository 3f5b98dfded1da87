"""The coordsync actor: turns pad cells into world points and hands them to the drone.

The pad frame's origin is the bottom-left corner of cell (0, 0); a cell's point is its centre on
the pad's surface. Coordsync knows the pad's pose in the world by one of the paper's two methods:

- hardcoded (the default): measured by hand, ``--pad-pose X,Y[,Z],YAW_DEG`` (the pad frame's
  origin, and its turn about the world's z, anticlockwise seen from above), as the sim's;
- apriltag: the latest PadPose that vision publishes (vision's ``--sync apriltag``), with its
  full rotation and height. Until one arrives, place requests are refused with a clear error.

Placing a block takes a whole flight, so the reply to a place request comes when the drone is done.
"""

from __future__ import annotations

import argparse
import math
import threading
from typing import Any

from llmdrone.actors.registry import add_grid_argument, pad_layout, parse_pad_pose
from llmdrone.actors.runtime import Actor, Bus, QueryError
from llmdrone.schemas import keys
from llmdrone.schemas.messages import (
    Cell,
    DroneTarget,
    Failure,
    PadPose,
    PlaceRequest,
    PlaceResult,
    Pose,
    Vec3,
)
from llmdrone.schemas.pad import PadLayout, PadPlacement

PLACE_TIMEOUT_S = 120.0
FLOOR_TOLERANCE_M = 0.005
"""A pad that vision finds this little below the world's floor (z = 0, the flight volume's floor)
lies on it: its pose is that noisy in z, and the drone refuses points under the floor."""
NO_POSE = (
    "no pad pose from vision yet: coordsync runs with --sync apriltag, so it waits for vision "
    "(--sync apriltag) to see the origin tag and the pad's four tags with a calibrated camera"
)


def pad_to_world_point(pose: Pose, point_m: Vec3) -> Vec3:
    """A pad-frame point in the world, through a pose: rotation * p + translation."""
    qx, qy, qz, qw = pose.rotation_xyzw
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    px, py, pz = point_m
    # v' = v + 2w (q x v) + 2 q x (q x v)
    cx, cy, cz = qy * pz - qz * py, qz * px - qx * pz, qx * py - qy * px
    ccx, ccy, ccz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx
    tx, ty, tz = pose.translation_m
    return (
        px + 2 * (qw * cx + ccx) + tx,
        py + 2 * (qw * cy + ccy) + ty,
        pz + 2 * (qw * cz + ccz) + tz,
    )


def heading_deg(pose: Pose) -> float:
    """A pose's turn about the world's z: where its x axis points, seen from above."""
    turned = Pose(translation_m=(0.0, 0.0, 0.0), rotation_xyzw=pose.rotation_xyzw)
    x, y, _ = pad_to_world_point(turned, (1.0, 0.0, 0.0))
    return math.degrees(math.atan2(y, x))


def cell_to_world_by_pose(layout: PadLayout, cell: Cell, pose: Pose) -> Vec3:
    """The world point at the centre of a cell, on the pad's surface, for a pad at a pose."""
    x, y = layout.cell_centre_m(cell)
    return pad_to_world_point(pose, (x, y, 0.0))


class CoordSync:
    def __init__(
        self, actor: Bus, layout: PadLayout, placement: PadPlacement | None = None, sync: str = "hardcoded"
    ) -> None:
        self.actor = actor
        self.layout = layout
        self.placement = placement or PadPlacement()
        """Where the pad lies, for the hardcoded method."""
        self.sync = sync
        self.pose: PadPose | None = None
        """The latest pad pose from vision (apriltag only)."""
        self._lock = threading.Lock()

    def start(self) -> None:
        if self.sync == "apriltag":
            self.actor.subscribe(keys.VISION_PAD, self.on_pad_pose, history=True)

    def on_pad_pose(self, pose: PadPose) -> None:
        if pose.method != "apriltag":
            return
        with self._lock:
            first, self.pose = self.pose is None, pose
        if first:
            x, y, z = pose.pad_to_world.translation_m
            self.actor.log(
                "info",
                f"pad pose from vision: its origin at ({x:.4f}, {y:.4f}, {z:.4f}) m",
                tags=",".join(str(t) for t in pose.tags_seen),
            )

    def drop_point(self, cell: Cell) -> tuple[Vec3, float] | None:
        """Where a cell is in the world, and the pad's turn about z there; None while the apriltag
        method has no pose yet."""
        if self.sync != "apriltag":
            return self.placement.cell_point(self.layout, cell), self.placement.yaw_deg
        with self._lock:
            pose = self.pose
        if pose is None:
            return None
        x, y, z = cell_to_world_by_pose(self.layout, cell, pose.pad_to_world)
        return (x, y, 0.0 if -FLOOR_TOLERANCE_M < z < 0 else z), heading_deg(pose.pad_to_world)

    def place(self, request: PlaceRequest) -> PlaceResult:
        if not self.layout.contains(request.cell):
            n = self.layout.cells
            return self._fail(request, f"cell {request.cell} is off the {n}x{n} pad")
        drop = self.drop_point(request.cell)
        if drop is None:
            return self._fail(request, NO_POSE)
        point, yaw_deg = drop
        target = DroneTarget(
            build_id=request.build_id, action_id=request.action_id, drop_m=point, drop_yaw_deg=yaw_deg
        )
        try:
            return self.actor.query(keys.DRONE_PLACE, target, timeout_s=PLACE_TIMEOUT_S)
        except QueryError as exc:
            return self._fail(request, str(exc), exc.failure)

    def _fail(self, request: PlaceRequest, error: str, failure: Failure = Failure.REFUSED) -> PlaceResult:
        self.actor.log("error", f"cannot place action {request.action_id}: {error}")
        return PlaceResult(
            build_id=request.build_id, action_id=request.action_id, ok=False, error=error, failure=failure
        )


def parse_point(text: str) -> Vec3:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from None
    return x, y, z


def add_pad_pose_arguments(parser: Any) -> None:
    """The hand-measured pad pose of the hardcoded method (an ArgumentParser or a group of one),
    spelled as the sim's --pad-pose, and its old spelling for one release."""
    parser.add_argument(
        "--pad-pose",
        type=parse_pad_pose,
        default=None,
        metavar="X,Y[,Z],YAW_DEG",
        help="hardcoded: where the pad lies in the world: its bottom-left grid corner at X,Y (and Z) "
        "metres, turned YAW_DEG about z, anticlockwise seen from above (default 0,0,0)",
    )
    parser.add_argument(
        "--pad-origin",
        type=parse_point,
        default=None,
        metavar="X,Y,Z",
        help="deprecated: --pad-pose X,Y,Z,YAW_DEG",
    )
    parser.add_argument("--pad-yaw", type=float, default=None, metavar="DEG", help="deprecated: --pad-pose")


def hardcoded_placement(args: argparse.Namespace) -> tuple[PadPlacement, str]:
    """The pad's placement from --pad-pose, or from the old --pad-origin and --pad-yaw with a
    warning to say so (empty when there is none to give)."""
    origin, yaw = getattr(args, "pad_origin", None), getattr(args, "pad_yaw", None)
    pose: PadPlacement | None = getattr(args, "pad_pose", None)
    if origin is None and yaw is None:
        return pose or PadPlacement(), ""
    if pose is not None:
        raise SystemExit(
            "--pad-pose says where the pad lies: give it alone, without --pad-origin or --pad-yaw"
        )
    x, y, z = origin or (0.0, 0.0, 0.0)
    placement = PadPlacement(x, y, yaw or 0.0, z)
    warning = (
        "--pad-origin and --pad-yaw go in the next release: give --pad-pose "
        f"{x:g},{y:g},{z:g},{placement.yaw_deg:g} instead"
    )
    return placement, warning


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    parser.add_argument(
        "--sync",
        choices=["hardcoded", "apriltag"],
        default="hardcoded",
        help="where the pad is: hardcoded from --pad-pose, or apriltag, the pose vision publishes "
        "(default hardcoded)",
    )
    add_pad_pose_arguments(parser)


def run(actor: Actor, args: argparse.Namespace) -> None:
    placement, warning = hardcoded_placement(args)
    if warning:
        actor.log("warning", warning)
    coordsync = CoordSync(actor, pad_layout(args), placement, args.sync)
    coordsync.start()
    actor.serve(keys.COORDSYNC_PLACE, coordsync.place)
    actor.log("info", f"coordsync ready ({args.sync} sync)")
    actor.run_until_stopped()
