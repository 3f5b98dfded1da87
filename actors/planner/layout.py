"""Moving a design around the grid: its rotations, reflections and shifts, and the re-layout that
reuses the most blocks already placed."""

from __future__ import annotations

from collections.abc import Iterable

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


def placements(design: Cells, grid: int) -> Iterable[tuple[int, str, Cells]]:
    """Every distinct rotation, reflection and shift of a design that fits the grid, as
    ``(symmetry index, symmetry name, cells)``; index 0 is the design's own orientation."""
    seen: set[frozenset[Cell]] = set()
    for index, (name, transform) in enumerate(_SYMMETRIES):
        turned = {transform(x, y) for x, y in design}
        min_x, min_y, w, h = bounds(turned)
        base = shifted(turned, -min_x, -min_y)
        for dx in range(grid - w + 1):
            for dy in range(grid - h + 1):
                candidate = frozenset(shifted(base, dx, dy))
                if candidate not in seen:
                    seen.add(candidate)
                    yield index, name, set(candidate)


def relayout(design: Cells, placed: Cells, grid: int, previous: Cells) -> tuple[str, Cells]:
    """The placement of a design that keeps the most placed blocks, then needs the fewest new
    ones, then keeps the design's own orientation, then stays closest to the previous target.
    Returns a description of the move and the cells."""
    best_key: tuple[int, int, int, int] | None = None
    best: tuple[str, Cells] = ("as planned", set(previous))
    for index, name, candidate in placements(design, grid):
        kept, new = len(candidate & placed), len(candidate - placed)
        key = (kept, -new, -index, len(candidate & previous))
        if best_key is None or key > best_key:
            best_key, best = key, (name, candidate)
    return best
