"""The offline planner: deterministic, instant, no API key. It reads a request into a design
program (parse.py) and compiles that to cells (draw.py). Words it could not read are reported with
what it did understand; it never guesses a shape it did not read. A request in which a number, or
a word naming a shape, a place or a size, went unread is refused, for what it would build is not
what was asked; best effort builds the rest anyway and says so.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field

from llmdrone.actors.planner.draw import ProgramError, compile_program
from llmdrone.actors.planner.layout import Cells, bounds, build_order, relayout
from llmdrone.actors.planner.parse import Unreadable, read_request
from llmdrone.actors.planner.words import names_something
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas.messages import Cell


class NotUnderstood(LlmDroneError):
    """A request the offline planner cannot read at all, or one whose design does not fit the grid."""


@dataclass(frozen=True)
class Design:
    title: str
    cells: Cells
    unknown: list[str] = field(default_factory=list)
    """Words of the request that were not understood; the design is what the rest means."""

    @property
    def unread(self) -> list[str]:
        """The unknown numbers and words that name a shape, a place or a size, each once."""
        return list(dict.fromkeys(w for w in self.unknown if names_something(w)))


def vocabulary() -> str:
    return (
        "shapes (square, rectangle, line, row, column, diagonal, triangle, circle, diamond, plus, X, "
        "border, checkerboard, stripes, corners, heart, star, smiley, arrow, staircase, letters and "
        "digits), sizes ('3 by 4', 'size 5', 'full width', 'touching the edges'), places ('top left', "
        "'at (2, 3)', 'at x=3', 'one cell in from the edge'), and 'around', 'next to', 'above', 'in "
        "each corner', 'mirrored', 'rotated', 'without', 'complete', 'extend'; see docs/planner.md"
    )


_NEGATIVE_CELL = re.compile(r"[(\[]\s*-\s*\d+\s*,\s*-?\s*\d+\s*[)\]]|[(\[]\s*-?\s*\d+\s*,\s*-\s*\d+\s*[)\]]")


def design_for(request: str, grid: int, existing: Iterable[Cell] = ()) -> Design:
    """The cells a request asks for on a ``grid x grid`` pad that already holds ``existing``."""
    if negative := _NEGATIVE_CELL.search(request):
        raise NotUnderstood(
            f"{negative.group(0)} has a negative coordinate; cells run from (0, 0) at the bottom left"
        )
    try:
        reading = read_request(request, grid)
    except Unreadable as exc:
        raise NotUnderstood(
            f"the offline planner does not understand {request!r}: it found nothing to draw in {exc}. "
            f"It knows {vocabulary()}. Use an LLM planner for anything else."
        ) from None
    try:
        cells = compile_program(reading.program, grid, existing)
    except ProgramError as exc:
        raise NotUnderstood(f"{request!r}, read as {reading.program.title}, cannot be drawn: {exc}") from None
    return Design(reading.program.title, cells, reading.unknown)


def replan(
    design: Design, placed: Cells, grid: int, previous: Cells, blocked: AbstractSet[Cell] = frozenset()
) -> tuple[str, Cells]:
    """Lay the design out again around the blocks already placed and clear of blocked cells.
    Returns a reason and the new target: the rotation, reflection and shift of the whole design
    that keeps the most placed blocks, or, where none is clear, the previous target less the
    blocked cells."""
    how, target = relayout(design.cells, placed, grid, previous, blocked)
    kept = len(target & placed)
    (px, py, _, _), (tx, ty, _, _) = bounds(previous), bounds(target)
    moves = []
    if tx != px:
        moves.append(f"{abs(tx - px)} {'right' if tx > px else 'left'}")
    if ty != py:
        moves.append(f"{abs(ty - py)} {'up' if ty > py else 'down'}")
    where = ", ".join(
        ([] if how == "as planned" else [how]) + (["shifted " + " and ".join(moves)] if moves else [])
    )
    if target == previous:
        return f"continuing as planned; {kept} of {len(placed)} placed blocks fit the design", target
    return f"re-laid the design out {where} so that it keeps {kept} of {len(placed)} placed blocks", target


def _refusal(request: str, design: Design) -> str:
    """Why a design that left out part of its request is not built, naming the words."""
    return (
        f"the offline planner did not understand {_quoted(design.unread)} in {request!r}, so it "
        f"builds nothing: it read only {design.title!r}. Reword those words, use an LLM planner, or "
        f"build what it read with `llmdrone build --best-effort` (best_effort = true in the planner "
        f"config)."
    )


def _quoted(words: list[str]) -> str:
    return ", ".join(repr(w) for w in words)


def plan_answer(
    request: str,
    grid: int,
    occupied: Iterable[Cell],
    replanning: bool,
    previous_target: Iterable[Cell],
    blocked: Iterable[Cell] = (),
    best_effort: bool = False,
) -> dict[str, object]:
    """The offline planner's answer, in the shape a model is asked for (see prompt.PLAN_SCHEMA).
    Raises NotUnderstood for a request it read only in part, unless best_effort."""
    placed = set(occupied)
    design = design_for(request, grid, placed)
    if design.unread and not best_effort:
        raise NotUnderstood(_refusal(request, design))
    if replanning:
        reasoning, target = replan(design, placed, grid, set(previous_target), set(blocked))
    else:
        reasoning, target = f"drew {design.title}", design.cells
        if design.unread:
            reasoning = f"best effort, a partial reading: {reasoning}"
        if design.unknown:
            reasoning += f"; did not understand {_quoted(design.unknown)}"
    return {
        "title": design.title,
        "new_cells": [list(c) for c in build_order(target - placed)],
        "existing_cells_used": [list(c) for c in build_order(target & placed)],
        "reasoning": reasoning,
        "recoverable": True,
    }
