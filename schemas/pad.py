"""The build pad's geometry, shared by the sim, vision and coordsync.

The pad frame is the world frame of one site: its origin is the bottom-left corner of cell (0, 0),
``x`` runs along the columns, ``y`` along the rows, ``z`` up, all in metres. Four tag36h11
AprilTags sit just outside the grid's corners, ids 0 to 3 counter-clockwise from the bottom left.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import msgspec

from llmdrone.base.errors import LlmDroneError
from llmdrone.base.toml import load_toml

from .messages import Cell, Vec3

DRONE_BODY_M: Vec3 = (0.092, 0.092, 0.03)
"""The drone's body as a box (a Crazyflie 2.1 is 92 mm motor to motor)."""
FLIGHT_MARGIN_M = 0.15
"""How far the drone may stray beyond the pad, the supply and its home."""
FLIGHT_CEILING_M = 0.6
ORIGIN_TAG_GAP_M = 0.02
"""Between the printed pad's edge and the default origin tag's white border."""


class PadFileError(LlmDroneError):
    """A pad file that cannot be read or describes an impossible pad."""


class PadLayout(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The pad, the block supply and the drone's home. The defaults are the paper's: a grid of
    19.05 mm (3/4 inch) cells and a row of 15 pickup slots. A pad file (TOML, these field names)
    describes another pad; see deploy/pad.toml."""

    cells: int = 10
    """Cells per side."""
    cell_m: float = 0.01905
    block_m: float = 0.016
    """Side of a block: a cube that fits its cell with 3 mm to spare."""
    surface: Literal["humps", "flat"] = "humps"
    """humps: the paper's pad, a raised truncated pyramid with a magnet at its top in every cell,
    and blocks hollowed underneath to fit one, with the same hump on top (sim/blocks.py); flat: a
    flat pad and plain cubes, whose magnets take a block that comes within 3 mm."""
    hump_base_m: float = 0.011
    hump_top_m: float = 0.005
    hump_height_m: float = 0.004
    """The humps' sizes are ours, read off the paper's photo of its pad as a share of a cell: a
    base a little over half the cell, a flat top about a quarter of it, a few millimetres high."""
    hump_clearance_m: float = 0.0005
    """How much larger, all round, the hollow under a block is than the hump it fits."""
    bevel_m: float = 0.0015
    """The bevel on a block's outer edges, top and bottom."""
    magnet_pull_n: float = 0.6
    """The pull of a pad's (or a block's top) magnet on a block's, at contact: a little more than
    the drone's hanging magnet holds (0.5 N), as a stronger magnet must be."""
    magnet_reach_m: float = 0.003
    """Where that pull has fallen to a quarter; at a centimetre it is under 1%."""
    block_kg: float = 0.005
    """A printed block with its magnet. With the drone's hanging magnet this stays well within
    the Crazyflie's 15 g payload."""
    tag_m: float = 0.03
    """Side of a tag's black square."""
    tag_gap_m: float = 0.01
    """Gap between the grid's edge and a tag."""
    supply_slots: int = 15
    supply_columns: int = 2
    """The supply's slots stand in columns along y, centred on the pad's middle row; slot 0 is at
    the low-y end of the column nearest the pad."""
    supply_pitch_m: float = 0.03
    """Between neighbouring slots, along a column and across: 14 mm between blocks, so that a
    drone a centimetre off never catches a neighbour's block (at 19.05 mm it did)."""
    supply_x_m: float = -0.09
    """x of the column nearest the pad; the others stand a pitch further each."""
    home_m: Vec3 = (-0.16, 0.095, 0.0)
    """Where the drone takes off and lands."""
    tray_m: Vec3 = (-0.16, 0.0, 0.0)
    """A magnetic tray beside home, where the drone drops a block it should not hold."""
    tether_m: float = 0.04
    """How far below the drone's centre its magnet hangs."""
    origin_tag_id: int = 4
    """The world's origin tag, for vision's AprilTag sync: a tag36h11 tag lying at a known pose
    in the world frame (the drone's positioning frame), beside the pad, in the camera's view."""
    origin_tag_m: Vec3 | None = None
    """World position of the origin tag's centre; by default ORIGIN_TAG_GAP_M beyond the printed
    pad's right edge, level with the pad's middle row, on the floor."""
    origin_tag_size_m: float = 0.04
    """Side of the origin tag's black square."""
    origin_tag_yaw_deg: float = 0.0
    """The origin tag's turn about the world's z: 0 has its top row towards the world's +y."""

    @classmethod
    def load(cls, path: Path | None, cells: int | None = None) -> PadLayout:
        """The layout of a pad file, or the default pad; cells, when given, overrides the file's."""
        layout = cls() if path is None else load_toml(path, cls, "the pad file", PadFileError)
        if cells is not None:
            layout = msgspec.structs.replace(layout, cells=cells)
        layout.check()
        return layout

    def check(self) -> None:
        if self.cells < 1:
            raise PadFileError(f"a pad needs at least one cell per side, not {self.cells}")
        if not 0 < self.block_m < self.cell_m:
            raise PadFileError(f"a block of {self.block_m} m does not fit a cell of {self.cell_m} m")
        if self.surface == "humps":
            opening = self.hump_base_m / 2 + self.hump_clearance_m
            if not 0 < self.hump_top_m < self.hump_base_m or self.hump_height_m <= 0:
                raise PadFileError("a hump needs a top narrower than its base, and a positive height")
            if opening + self.bevel_m >= self.block_m / 2 or self.hump_height_m >= self.block_m / 2:
                raise PadFileError(
                    f"a hump of {self.hump_base_m} m by {self.hump_height_m} m, with its clearance and "
                    f"the bevel, leaves no wall in a block of {self.block_m} m"
                )
        if self.supply_slots < 1 or self.supply_columns < 1 or self.supply_pitch_m < self.block_m:
            raise PadFileError(
                "the supply needs at least one slot and one column, each slot wider than a block"
            )
        if self.origin_tag_id in self.tag_centres_m():
            raise PadFileError(f"the origin tag's id {self.origin_tag_id} is one of the pad's tags, 0 to 3")
        if self.origin_tag_size_m <= 0:
            raise PadFileError("the origin tag needs a positive size")

    @property
    def size_m(self) -> float:
        return self.cells * self.cell_m

    @property
    def margin_m(self) -> float:
        """How far the printed pad reaches beyond the grid on each side."""
        return self.tag_gap_m + self.tag_m * 1.5

    def contains(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.cells and 0 <= cell[1] < self.cells

    def cell_centre_m(self, cell: Cell) -> tuple[float, float]:
        return ((cell[0] + 0.5) * self.cell_m, (cell[1] + 0.5) * self.cell_m)

    def cell_at(self, x_m: float, y_m: float) -> Cell | None:
        """The cell under a pad point, or None off the grid."""
        cell = (int(x_m // self.cell_m), int(y_m // self.cell_m))
        return cell if self.contains(cell) else None

    def tag_centres_m(self) -> dict[int, tuple[float, float]]:
        offset = self.tag_gap_m + self.tag_m / 2
        lo, hi = -offset, self.size_m + offset
        return {0: (lo, lo), 1: (hi, lo), 2: (hi, hi), 3: (lo, hi)}

    def origin_tag_centre_m(self) -> Vec3:
        """Where the origin tag's centre lies in the world (see origin_tag_m)."""
        if self.origin_tag_m is not None:
            return self.origin_tag_m
        x = self.size_m + self.margin_m + ORIGIN_TAG_GAP_M + self.origin_tag_size_m * 0.75
        return (x, self.size_m / 2, 0.0)

    def supply_slot_m(self, slot: int) -> Vec3:
        """Where a slot's block rests, on the floor (see supply_columns)."""
        if not 0 <= slot < self.supply_slots:
            raise ValueError(f"slot {slot} is not one of the {self.supply_slots} supply slots")
        per_column = -(-self.supply_slots // self.supply_columns)
        column, row = divmod(slot, per_column)
        first = self.size_m / 2 - (per_column - 1) / 2 * self.supply_pitch_m
        return (self.supply_x_m - column * self.supply_pitch_m, first + row * self.supply_pitch_m, 0.0)

    def flight_volume_m(self) -> tuple[Vec3, Vec3]:
        """The box the drone may fly in, lowest corner first: the pad, the supply, home and the
        tray, with FLIGHT_MARGIN_M around them, from the floor up to FLIGHT_CEILING_M."""
        points = [(0.0, 0.0), (self.size_m, self.size_m), self.home_m[:2], self.tray_m[:2]]
        points += [self.supply_slot_m(i)[:2] for i in range(self.supply_slots)]
        xs, ys = [p[0] for p in points], [p[1] for p in points]
        low = (min(xs) - FLIGHT_MARGIN_M, min(ys) - FLIGHT_MARGIN_M, 0.0)
        high = (max(xs) + FLIGHT_MARGIN_M, max(ys) + FLIGHT_MARGIN_M, FLIGHT_CEILING_M)
        return low, high

    def in_flight_volume(self, point_m: Vec3) -> bool:
        low, high = self.flight_volume_m()
        return all(lo <= v <= hi for lo, v, hi in zip(low, point_m, high, strict=True))


def yaw_quaternion(deg: float) -> tuple[float, float, float, float]:
    """A turn of deg about z, as a quaternion (x, y, z, w)."""
    half = math.radians(deg) / 2
    return (0.0, 0.0, math.sin(half), math.cos(half))


class PadPlacement(msgspec.Struct, frozen=True):
    """Where the pad lies in the world: its frame's origin (the bottom-left corner of cell
    (0, 0)) at (x_m, y_m, z_m), turned by yaw_deg about z, anticlockwise seen from above. The
    default puts the pad frame on the world frame. coordsync's hardcoded method and the sim's
    printed pad both take it, as `--pad-pose`."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_deg: float = 0.0
    z_m: float = 0.0

    def to_world(self, x_m: float, y_m: float) -> tuple[float, float]:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        return self.x_m + c * x_m - s * y_m, self.y_m + s * x_m + c * y_m

    def to_pad(self, x_m: float, y_m: float) -> tuple[float, float]:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        dx, dy = x_m - self.x_m, y_m - self.y_m
        return c * dx + s * dy, -s * dx + c * dy

    def cell_point(self, layout: PadLayout, cell: Cell) -> Vec3:
        """The world point at the centre of a cell, on the pad's surface."""
        return (*self.to_world(*layout.cell_centre_m(cell)), self.z_m)

    def plane(self) -> tuple[tuple[float, float, float], ...]:
        """The 3x3 homogeneous transform of floor points from the pad frame to the world's."""
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        return ((c, -s, self.x_m), (s, c, self.y_m), (0.0, 0.0, 1.0))

    def quaternion(self) -> tuple[float, float, float, float]:
        return yaw_quaternion(self.yaw_deg)

    @classmethod
    def parse(cls, text: str) -> PadPlacement:
        """`X,Y,YAW_DEG` (on the floor) or `X,Y,Z,YAW_DEG`, metres and degrees; ValueError else."""
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            values = []
        if len(values) == 3:
            x, y, yaw = values
            return cls(x, y, yaw)
        if len(values) == 4:
            x, y, z, yaw = values
            return cls(x, y, yaw, z)
        raise ValueError(f"expected X,Y,YAW_DEG or X,Y,Z,YAW_DEG (metres, degrees), got {text!r}")
