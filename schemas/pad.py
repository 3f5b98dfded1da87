"""The build pad's geometry, shared by the sim, vision and coordsync.

The pad frame is the world frame of one site: its origin is the bottom-left corner of cell (0, 0),
``x`` runs along the columns, ``y`` along the rows, ``z`` up, all in metres. Four tag36h11
AprilTags sit just outside the grid's corners, ids 0 to 3 counter-clockwise from the bottom left.
"""

from __future__ import annotations

import msgspec

from .messages import Cell, Vec3

DRONE_BODY_M: Vec3 = (0.092, 0.092, 0.03)
"""The drone's body as a box (a Crazyflie 2.1 is 92 mm motor to motor). Its magnet is underneath."""
FLIGHT_MARGIN_M = 0.15
"""How far the drone may stray beyond the pad and the supply."""
FLIGHT_CEILING_M = 0.6


class PadLayout(msgspec.Struct, frozen=True, kw_only=True):
    cells: int = 10
    """Cells per side."""
    cell_m: float = 0.06
    tag_m: float = 0.05
    """Side of a tag's black square."""
    tag_gap_m: float = 0.015
    """Gap between the grid's edge and a tag."""
    block_m: float = 0.045
    supply_m: Vec3 = (-0.14, 0.0, 0.0)
    """Where the next block waits, relative to the middle of the pad's left edge."""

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

    def supply_position_m(self) -> Vec3:
        dx, dy, dz = self.supply_m
        return (dx, self.size_m / 2 + dy, dz)

    def flight_volume_m(self) -> tuple[Vec3, Vec3]:
        """The box the drone may fly in, lowest corner first: the pad and the supply, with
        FLIGHT_MARGIN_M around them, from the floor up to FLIGHT_CEILING_M."""
        sx, sy, _ = self.supply_position_m()
        low = (min(0.0, sx) - FLIGHT_MARGIN_M, min(0.0, sy) - FLIGHT_MARGIN_M, 0.0)
        high = (
            max(self.size_m, sx) + FLIGHT_MARGIN_M,
            max(self.size_m, sy) + FLIGHT_MARGIN_M,
            FLIGHT_CEILING_M,
        )
        return low, high

    def in_flight_volume(self, point_m: Vec3) -> bool:
        low, high = self.flight_volume_m()
        return all(lo <= v <= hi for lo, v, hi in zip(low, point_m, high, strict=True))
