"""Compile a design program (program.py) to the cells it means on an N x N grid.

Each step draws its shape in a box whose bottom-left cell is (0, 0), turns or mirrors it there,
then moves the box where the step says: against a reference, at a cell, or into a named region.
The steps' cells are added (or taken away) in order. A step that cannot be drawn raises
ProgramError saying which step and why, so that a model can be told what to fix.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from llmdrone.actors.planner import shapes
from llmdrone.actors.planner.font import GLYPHS
from llmdrone.actors.planner.layout import Cells, bounds, shifted
from llmdrone.actors.planner.program import Direction, Program, Step
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas.messages import Cell

Box = tuple[int, int, int, int]
"""(x, y, width, height): the bottom-left cell and the size."""

DRAWINGS: dict[str, tuple[Callable[[int, int], Cells], tuple[int, int] | None]] = {
    "point": (shapes.rectangle, (1, 1)),
    "rectangle": (shapes.rectangle, (4, 2)),
    "square": (shapes.rectangle, (3, 3)),
    "triangle": (shapes.triangle, (5, 3)),
    "right triangle": (shapes.right_triangle, (4, 4)),
    "circle": (shapes.ring, (5, 5)),
    "disc": (shapes.disc, (5, 5)),
    "diamond": (shapes.diamond, (5, 5)),
    "plus": (shapes.cross, (5, 5)),
    "x": (shapes.x_cross, (5, 5)),
    "diagonal": (shapes.diagonal, None),
    "anti-diagonal": (lambda w, h: {(x, min(w, h) - 1 - x) for x in range(min(w, h))}, None),
    "border": (shapes.border, None),
    "checkerboard": (shapes.checkerboard, (4, 4)),
    "stripes": (shapes.stripes, None),
    "heart": (shapes.heart, (5, 5)),
    "star": (shapes.star, (7, 7)),
    "smiley": (shapes.smiley, (5, 4)),
    "arrow": (shapes.arrow, (5, 5)),
    "staircase": (shapes.staircase, (4, 4)),
    "trapezoid": (shapes.trapezoid, (7, 3)),
}
"""Each boxed shape's drawing and default box; None for a shape that fills its area."""

SQUARE_BOXES = {"square", "circle", "disc", "diamond", "plus", "x", "diagonal", "anti-diagonal", "star"}
"""Shapes whose box is square when only one side is given."""

STEPS: dict[Direction, Cell] = {
    "right": (1, 0),
    "left": (-1, 0),
    "up": (0, 1),
    "down": (0, -1),
    "up right": (1, 1),
    "up left": (-1, 1),
    "down right": (1, -1),
    "down left": (-1, -1),
}
DEFAULT_LINE = 5


class ProgramError(LlmDroneError):
    """A design program that cannot be drawn on the grid."""


def compile_program(program: Program, grid: int, existing: Iterable[Cell] = ()) -> Cells:
    """Every cell the program's design fills, existing blocks it covers included."""
    placed = set(existing)
    cells: Cells = set()
    if not program.steps:
        raise ProgramError("the program has no steps")
    for number, step in enumerate(program.steps, 1):
        try:
            drawn = draw_step(step, grid, placed, cells)
        except ProgramError as exc:
            raise ProgramError(f"step {number} ({step.shape}): {exc}") from None
        cells = cells - drawn if step.remove else cells | drawn
    if not cells:
        raise ProgramError("the design has no cells left")
    return cells


def draw_step(step: Step, grid: int, existing: Cells, previous: Cells) -> Cells:
    if step.shape == "cells":
        cells = set(step.cells)
    elif step.shape == "corners":
        m = step.margin
        cells = {(x, y) for x in (m, grid - 1 - m) for y in (m, grid - 1 - m)}
    elif step.relation == "extend":
        cells = _extended(step, grid, existing if step.of == "existing" else previous)
    elif step.shape in ("row", "column") and step.relation in (None, "over"):
        cells = _row_or_column(step, grid, existing, previous)
    elif step.shape == "line" and step.at is not None:
        cells = _line(step)
    else:
        cells = _boxed(step, grid, existing, previous)
    return _on_grid(cells, step, grid)


def _boxed(step: Step, grid: int, existing: Cells, previous: Cells) -> Cells:
    draw = _drawing(step)
    reference = _reference(step, grid, existing, previous) if step.relation else None
    area = reference if step.relation == "inside" and reference is not None else _area(step, grid)
    w, h = _size(step, area, reference)
    if (w > grid or h > grid) and step.relation != "around":
        raise ProgramError(f"a {w} by {h} {step.shape} does not fit on a {grid}x{grid} grid")
    cells, w, h = _oriented(step, draw(w, h), w, h)
    if step.hollow:
        cells = shapes.outline(cells)
    if step.every_corner:
        m = step.margin
        spots = [(m, m), (grid - w - m, m), (m, grid - h - m), (grid - w - m, grid - h - m)]
        return {c for x, y in spots for c in shifted(cells, x, y)}
    x, y = _placed(step, w, h, area, reference, grid)
    return shifted(cells, x, y)


def _drawing(step: Step) -> Callable[[int, int], Cells]:
    if step.shape == "letter":
        char = step.char.upper()
        if char not in GLYPHS:
            raise ProgramError(f"there is no glyph for {step.char!r}: letters A to Z and digits 0 to 9")
        return shapes.from_picture(GLYPHS[char])
    if step.shape in ("line", "row", "column"):
        return shapes.rectangle
    if step.shape == "stripes" and step.direction in ("up", "down"):
        return lambda w, h: {(x, y) for x, y in shapes.rectangle(w, h) if x % 2 == 0}
    return DRAWINGS[step.shape][0]


def _size(step: Step, area: Box, reference: Box | None) -> tuple[int, int]:
    _, _, aw, ah = area
    if step.relation == "over" and reference is not None:
        return reference[2], reference[3]
    if step.relation == "around" and reference is not None:
        return reference[2] + 2, reference[3] + 2
    if step.shape in ("line", "row", "column"):
        n = step.length or step.width or (DEFAULT_LINE if step.shape == "line" else area[2])
        return (1, n) if step.direction in ("up", "down") or step.shape == "column" else (n, 1)
    default = (5, 5) if step.shape == "letter" else DRAWINGS[step.shape][1]
    if step.fill or (default is None and step.width is None):
        return aw, ah
    w, h = step.width or step.length, step.height
    if w is None and h is None:
        assert default is not None
        w, h = min(default[0], aw), min(default[1], ah)
    elif w is None or h is None:
        side = w or h or 1
        square = step.shape in SQUARE_BOXES or step.shape == "border" or step.shape == "letter"
        w, h = (side, side) if square or default is None else (side, max(1, side * default[1] // default[0]))
    if w < 1 or h < 1:
        raise ProgramError(f"a {w} by {h} box is empty")
    return w, h


def _oriented(step: Step, cells: Cells, w: int, h: int) -> tuple[Cells, int, int]:
    """The shape turned the way the step points it, then mirrored and rotated as it says, and
    its box's new size."""
    box = (cells, w, h)
    if step.shape == "triangle":
        box = {"down": _flip_tb, "left": _turn_ccw, "right": _turn_cw}.get(step.direction or "up", _same)(
            *box
        )
    elif step.shape == "arrow":
        box = {"left": _flip_lr, "up": _turn_ccw, "down": _turn_cw}.get(step.direction or "right", _same)(
            *box
        )
    elif step.shape == "right triangle":
        if "right" in step.right_angle:
            box = _flip_lr(*box)
        if "top" in step.right_angle:
            box = _flip_tb(*box)
    if step.mirror == "left to right":
        box = _flip_lr(*box)
    elif step.mirror == "top to bottom":
        box = _flip_tb(*box)
    for _ in range(step.rotate // 90):
        box = _turn_cw(*box)
    return box


Turned = tuple[Cells, int, int]


def _same(cells: Cells, w: int, h: int) -> Turned:
    return cells, w, h


def _flip_lr(cells: Cells, w: int, h: int) -> Turned:
    return {(w - 1 - x, y) for x, y in cells}, w, h


def _flip_tb(cells: Cells, w: int, h: int) -> Turned:
    return {(x, h - 1 - y) for x, y in cells}, w, h


def _turn_cw(cells: Cells, w: int, h: int) -> Turned:
    return {(y, w - 1 - x) for x, y in cells}, h, w


def _turn_ccw(cells: Cells, w: int, h: int) -> Turned:
    return {(h - 1 - y, x) for x, y in cells}, h, w


# --- where a box goes ----------------------------------------------------------------------------


def _area(step: Step, grid: int) -> Box:
    """The part of the grid a box is placed in, less the margin on every side."""
    half = grid // 2
    x, y, w, h = {
        "left half": (0, 0, half, grid),
        "right half": (half, 0, grid - half, grid),
        "bottom half": (0, 0, grid, half),
        "top half": (0, half, grid, grid - half),
    }.get(step.region or "", (0, 0, grid, grid))
    m = step.margin
    if 2 * m >= min(w, h):
        raise ProgramError(f"a margin of {m} leaves no room on a {grid}x{grid} grid")
    return x + m, y + m, w - 2 * m, h - 2 * m


def _placed(step: Step, w: int, h: int, area: Box, reference: Box | None, grid: int) -> Cell:
    if reference is not None and step.relation != "inside":
        return _against(step, w, h, reference)
    if step.at is not None:
        x, y = step.at
        if step.centred_on:
            return x - (w - 1) // 2, y - (h - 1) // 2
        return x - (w - 1 if "right" in step.corner else 0), y - (h - 1 if "top" in step.corner else 0)
    ax, ay, aw, ah = area
    region = step.region or "centre"
    x, y = ax + (aw - w) // 2, ay + (ah - h) // 2
    words = region.split()
    if "left" in words and "half" not in words:
        x = ax
    elif "right" in words and "half" not in words:
        x = ax + aw - w
    if "top" in words and "half" not in words:
        y = ay + ah - h
    elif "bottom" in words and "half" not in words:
        y = ay
    return x, y


def _against(step: Step, w: int, h: int, reference: Box) -> Cell:
    bx, by, bw, bh = reference
    if step.relation in ("around",):
        return bx - 1, by - 1
    if step.relation == "over":
        return bx, by
    if step.relation == "right of":
        return bx + bw, by + (bh - h) // 2
    if step.relation == "left of":
        return bx - w, by + (bh - h) // 2
    if step.relation == "above":
        return bx + (bw - w) // 2, by + bh
    return bx + (bw - w) // 2, by - h


def _reference(step: Step, grid: int, existing: Cells, previous: Cells) -> Box:
    if step.of == "grid":
        return 0, 0, grid, grid
    cells = existing if step.of == "existing" else previous or existing
    if not cells:
        raise ProgramError(
            "there are no blocks on the pad to place it against"
            if step.of == "existing"
            else "there is no earlier part to place it against"
        )
    return bounds(cells)


# --- lines ---------------------------------------------------------------------------------------


def _line(step: Step) -> Cells:
    """A line from its start cell: to its end cell, or the way it points."""
    assert step.at is not None
    if step.to is not None:
        return _segment(step.at, step.to, step.ends)
    dx, dy = STEPS[step.direction or "right"]
    n = step.length or step.width or DEFAULT_LINE
    x, y = step.at
    return {(x + i * dx, y + i * dy) for i in range(n)}


def _row_or_column(step: Step, grid: int, existing: Cells, previous: Cells) -> Cells:
    row = step.shape == "row"
    index = step.index
    if index is None and step.relation == "over":
        bx, by, _, _ = _reference(step, grid, existing, previous)
        index = by if row else bx
    if index is None:
        area = _area(step, grid)
        x, y = _placed(step, 1, 1, area, None, grid)
        index = y if row else x
    n = step.length or grid
    start = (step.at[0] if row else step.at[1]) if step.at is not None else (grid - n) // 2
    return {(start + i, index) if row else (index, start + i) for i in range(n)}


def _segment(start: Cell, end: Cell, ends: bool) -> Cells:
    (x0, y0), (x1, y1) = start, end
    dx, dy = x1 - x0, y1 - y0
    if dx and dy and abs(dx) != abs(dy):
        raise ProgramError(f"{list(start)} to {list(end)} is not a straight row, column or diagonal")
    n = max(abs(dx), abs(dy))
    sx, sy = (dx > 0) - (dx < 0), (dy > 0) - (dy < 0)
    cells = {(x0 + i * sx, y0 + i * sy) for i in range(n + 1)}
    return cells if ends else cells - {start, end}


def _extended(step: Step, grid: int, cells: Cells) -> Cells:
    """The reference's line continued to the grid's edge: both ways, or the way the step points."""
    if len(cells) < 2:
        raise ProgramError("extending needs a line of at least two blocks to continue")
    xs, ys = {x for x, _ in cells}, {y for _, y in cells}
    if len(ys) == 1:
        axis = [(1, 0)]
    elif len(xs) == 1:
        axis = [(0, 1)]
    elif all(x - y == next(iter(cells))[0] - next(iter(cells))[1] for x, y in cells):
        axis = [(1, 1)]
    elif all(x + y == sum(next(iter(cells))) for x, y in cells):
        axis = [(1, -1)]
    else:
        raise ProgramError("the blocks to extend are not on one row, column or diagonal")
    ways = [axis[0], (-axis[0][0], -axis[0][1])]
    if step.direction is not None:
        wanted = STEPS[step.direction]
        ways = [w for w in ways if w == wanted or (w[0] == wanted[0] and wanted[1] == 0 and w[1] == 0)]
        ways = ways or [STEPS[step.direction]]
    out = set(cells)
    for dx, dy in ways:
        end = max(cells, key=lambda c: c[0] * dx + c[1] * dy)
        x, y = end
        while 0 <= x + dx < grid and 0 <= y + dy < grid:
            x, y = x + dx, y + dy
            out.add((x, y))
    return out


def _on_grid(cells: Cells, step: Step, grid: int) -> Cells:
    if step.relation == "around":
        return {(x, y) for x, y in cells if 0 <= x < grid and 0 <= y < grid}
    outside = sorted(c for c in cells if not (0 <= c[0] < grid and 0 <= c[1] < grid))
    if outside:
        raise ProgramError(f"it needs cells off the {grid}x{grid} grid: {[list(c) for c in outside[:6]]}")
    return cells
