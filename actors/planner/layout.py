"""Moving a design around the grid: its rotations, reflections and shifts, and the re-layout that
reuses the most blocks already placed."""

from __future__ import annotations

from collections.abc import Iterable
from collections.abc import Set as AbstractSet

from llmdrone.schemas.messages import Cell

Cells = set[Cell]

_SYMMETRIES = (
    ("as planned", lambda x, y: (x, y)),
    ("rotated 90 degrees", lambda x, y: (-y, x)),
    ("rotated 180 degrees", lambda x, y: (-x, -y)),
    ("rotated 270 degrees", lambda x, y: (y, -x)),
    ("mirrored left to right", lambda x, y: (-x, y)),
    ("mirrored top to bottom", lambda x, y: (x, -y)),
    ("mirrored on the diagonal", lambda x, y: (y, x)),
    ("mirrored on the other diagonal", lambda x, y: (-y, -x)),
)


def bounds(cells: Iterable[Cell]) -> tuple[int, int, int, int]:
    """``(min_x, min_y, width, height)`` of a non-empty set of cells."""
    xs, ys = zip(*cells, strict=True)
    return min(xs), min(ys), max(xs) - min(xs) + 1, max(ys) - min(ys) + 1


def shifted(cells: Iterable[Cell], dx: int, dy: int) -> Cells:
    return {(x + dx, y + dy) for x, y in cells}


def build_order(cells: Iterable[Cell]) -> list[Cell]:
    """Bottom row first, left to right within a row."""
    return sorted(cells, key=lambda c: (c[1], c[0]))


def placing_order(cells: Iterable[Cell], placed: Iterable[Cell]) -> list[Cell]:
    """The cells in their given order, except that one whose block would be lowered between two
    placed neighbours (left and right, or below and above) waits while another can go first:
    such a block meets a neighbour's edge whenever the drone is a few millimetres off."""
    done, waiting, order = set(placed), list(cells), []
    while waiting:
        cell = next((c for c in waiting if not _between_two(c, done)), waiting[0])
        waiting.remove(cell)
        order.append(cell)
        done.add(cell)
    return order


def _between_two(cell: Cell, placed: set[Cell]) -> bool:
    x, y = cell
    return {(x - 1, y), (x + 1, y)} <= placed or {(x, y - 1), (x, y + 1)} <= placed


def orientations(design: Cells) -> Iterable[tuple[int, str, Cells, int, int]]:
    """Each rotation and reflection of a design, moved so that its box starts at (0, 0), as
    ``(symmetry index, name, cells, width, height)``; index 0 is the design's own orientation."""
    for index, (name, transform) in enumerate(_SYMMETRIES):
        turned = {transform(x, y) for x, y in design}
        min_x, min_y, w, h = bounds(turned)
        yield index, name, shifted(turned, -min_x, -min_y), w, h


def relayout(
    design: Cells, placed: Cells, grid: int, previous: Cells, blocked: AbstractSet[Cell] = frozenset()
) -> tuple[str, Cells]:
    """The placement of a design clear of blocked cells that keeps the most placed blocks, then
    needs the fewest new ones, then keeps the design's own orientation, then stays closest to the
    previous target. Where no placement of the whole design is clear, the previous target less
    the blocked cells. Returns a description of the move and the cells.

    Only layouts that put some design cell on some placed block can keep a block, so those are
    the only shifts searched, besides the previous target itself; with blocked cells in the
    previous target, every shift is."""
    complete = not previous & blocked
    best: tuple[str, Cells] = ("as planned" if complete else "less the blocked cells", previous - blocked)
    best_key = (complete, len(previous & placed), -len(previous - placed - blocked), 0, len(previous))
    for index, name, base, w, h in orientations(design):
        shifts = {(px - bx, py - by) for bx, by in base for px, py in placed}
        if not complete:
            shifts |= {(dx, dy) for dx in range(grid) for dy in range(grid)}
        for dx, dy in shifts:
            if not (0 <= dx <= grid - w and 0 <= dy <= grid - h):
                continue
            candidate = shifted(base, dx, dy)
            if candidate & blocked:
                continue
            key = (True, len(candidate & placed), -len(candidate - placed), -index, len(candidate & previous))
            if key > best_key:
                best_key, best = key, (name, candidate)
    return best
