"""The offline planner: deterministic, instant, no API key. It reads the vocabulary listed in the
README and says so clearly when a request is outside it; it never guesses.

A request may have several parts ("a border, then a cross"); each part is drawn in turn and the
design is their union, in order.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from llmdrone.actors.planner.font import GLYPHS
from llmdrone.actors.planner.layout import bounds, build_order, relayout, shifted
from llmdrone.actors.planner.shapes import SHAPES, Cells, Shape, border, from_picture
from llmdrone.errors import LlmDroneError
from llmdrone.schemas.messages import Cell

_NUMBERS = (
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen fifteen "
    "sixteen seventeen eighteen nineteen twenty"
)
NUMBER_WORDS = {word: value for value, word in enumerate(_NUMBERS.split(" "))}
_PARTS = re.compile(r"\s*(?:,?\s*\band then\b|,?\s*\bthen\b|;)\s*")
_CELL = re.compile(r"\(\s*(-?\d+)\s*,\s*(-?\d+)\s*\)")
_BY = re.compile(r"\b(\d+)\s*(?:by|x)\s*(\d+)\b")
_SIZE = re.compile(
    r"\b(?:size|side|length|width|of)\s+(\d+)\b|\b(\d+)\s+(?:cells?|blocks?)?\s*(?:wide|long)\b"
)
_GLYPH = re.compile(r"\b(?:letter|character)\s+([a-z])\b|\b(?:digit|number|numeral)\s+(\d)\b")
_ROW = re.compile(r"\brow\s+(\d+)\b")
_COLUMN = re.compile(r"\bcolumn\s+(\d+)\b")
_AROUND = re.compile(r"\b(around|surround|surrounding|encircle|enclose)\b")
_WHOLE_PAD = re.compile(r"\b(grid|pad|edge|edges|perimeter)\b")
_LARGEST = re.compile(r"\b(largest|biggest|as large as|as big as|fill|whole|entire|full)\b")


class NotUnderstood(LlmDroneError):
    """A request outside the offline planner's vocabulary, or one that cannot fit the grid."""


@dataclass(frozen=True)
class Design:
    title: str
    cells: Cells


def vocabulary() -> str:
    return (
        "shapes: " + ", ".join(SHAPES) + "; letters A to Z ('the letter H') and digits 0 to 9; "
        "rows and columns ('row 3', 'the left column'); horizontal and vertical lines; sizes "
        "('3 by 3', 'size 4', 'small', 'large', 'largest'); positions ('top right', 'centred'); "
        "explicit cells such as '(2, 3)'; blocks 'around' the existing ones; and several parts "
        "joined by 'then'"
    )


def design_for(request: str, grid: int, existing: Iterable[Cell] = ()) -> Design:
    """The cells a request asks for on a ``grid x grid`` pad that already holds ``existing``."""
    text = _normalise(request)
    parts = [p for p in _PARTS.split(text) if p.strip(" ,.")]
    if not parts:
        raise NotUnderstood(f"the offline planner does not understand {request!r}: it is empty")
    occupied = set(existing)
    cells: Cells = set()
    titles = []
    for part in parts:
        design = _part(part, grid, occupied | cells, request)
        cells |= design.cells
        titles.append(design.title)
    outside = sorted(c for c in cells if not (0 <= c[0] < grid and 0 <= c[1] < grid))
    if outside:
        raise NotUnderstood(f"{request!r} needs cells off the {grid}x{grid} grid: {outside}")
    return Design(", then ".join(titles), cells)


_NEGATIVE_CELL = re.compile(r"\(\s*-\s*\d+\s*,\s*-?\s*\d+\s*\)|\(\s*-?\s*\d+\s*,\s*-\s*\d+\s*\)")


def _normalise(text: str) -> str:
    if negative := _NEGATIVE_CELL.search(text):
        raise NotUnderstood(
            f"{negative.group(0)} has a negative coordinate; cells run from (0, 0) at the bottom left"
        )
    text = text.lower().replace("\u00d7", "x").replace("-", " ")
    for word, value in NUMBER_WORDS.items():
        text = re.sub(rf"\b{word}\b", str(value), text)
    return re.sub(r"\s+", " ", text).strip()


def _part(text: str, grid: int, occupied: Cells, request: str) -> Design:
    """One part of a request: the first reading below that matches, or NotUnderstood."""
    explicit = [(int(x), int(y)) for x, y in _CELL.findall(text)]
    found = _find_shape(text)
    if _AROUND.search(text) and not explicit:
        return _around(text, grid, occupied, found[0] if found else None)
    if match := _GLYPH.search(text):
        char = (match.group(1) or match.group(2)).upper()
        rest = _GLYPH.sub(" ", text)
        return _placed(
            f"the {'letter' if char.isalpha() else 'digit'} {char}",
            from_picture(GLYPHS[char]),
            _size(rest, (5, 5), True, grid),
            rest,
            grid,
            explicit,
        )
    if line := _line(text, grid, explicit):
        return line
    if found is None:
        if explicit:
            return Design("explicit cells", set(explicit))
        raise NotUnderstood(
            f"the offline planner does not understand {text!r} in {request!r}. It knows {vocabulary()}. "
            "Use an LLM planner for anything else."
        )
    name, shape = found
    rest = text
    for word in shape.words:
        rest = rest.replace(word, " ")
    title = name if name in ("smiley face", "heart", "star") else None
    return _placed(
        title or name,
        shape.draw,
        _size(rest, shape.default_size, shape.square_box, grid),
        rest,
        grid,
        explicit,
        sized_title=title is None,
    )


def _placed(
    name: str,
    draw: Callable[[int, int], Cells],
    size: tuple[int, int],
    rest: str,
    grid: int,
    explicit: list[Cell],
    sized_title: bool = False,
) -> Design:
    w, h = size
    if w > grid or h > grid or w < 1 or h < 1:
        raise NotUnderstood(f"a {w} by {h} {name} does not fit on a {grid}x{grid} grid")
    dx, dy = explicit[0] if explicit else _position(rest, w, h, grid)
    title = f"{w} by {h} {name}" if sized_title else name
    return Design(title, shifted(draw(w, h), dx, dy))


def _find_shape(text: str) -> tuple[str, Shape] | None:
    for name, shape in SHAPES.items():
        if any(re.search(rf"\b{re.escape(word)}", text) for word in shape.words):
            return name, shape
    return None


def _line(text: str, grid: int, explicit: list[Cell]) -> Design | None:
    """Rows, columns and straight lines."""
    if match := _ROW.search(text):
        y = int(match.group(1))
        return Design(f"row {y}", {(x, y) for x in range(grid)})
    if match := _COLUMN.search(text):
        x = int(match.group(1))
        return Design(f"column {x}", {(x, y) for y in range(grid)})
    for words, y in ((("bottom row", "first row"), 0), (("top row", "last row"), grid - 1)):
        if any(w in text for w in words):
            return Design(words[0], {(x, y) for x in range(grid)})
    for words, x in ((("left column", "first column"), 0), (("right column", "last column"), grid - 1)):
        if any(w in text for w in words):
            return Design(words[0], {(x, y) for y in range(grid)})
    vertical = re.search(r"\bvertical\b", text)
    if not (vertical or re.search(r"\b(horizontal )?line\b", text)):
        return None
    length = grid if _LARGEST.search(text) else min(grid, 5)
    if match := _SIZE.search(text):
        length = int(match.group(1) or match.group(2))
    if length > grid:
        raise NotUnderstood(f"a line of {length} does not fit on a {grid}x{grid} grid")
    w, h = (1, length) if vertical else (length, 1)
    dx, dy = explicit[0] if explicit else _position(text, w, h, grid)
    cells = {(dx, dy + i) for i in range(length)} if vertical else {(dx + i, dy) for i in range(length)}
    return Design(f"{'vertical' if vertical else 'horizontal'} line of {length}", cells)


def _around(text: str, grid: int, occupied: Cells, name: str | None) -> Design:
    """A border around the whole pad, or a ring of blocks around the ones already there."""
    if _WHOLE_PAD.search(text) and not re.search(r"\b(existing|block|blocks|them|those)\b", text):
        return Design("border around the grid", border(grid, grid))
    if not occupied:
        raise NotUnderstood(f"{text!r} asks to surround existing blocks, but the pad is empty")
    min_x, min_y, w, h = bounds(occupied)
    ring = shifted(border(w + 2, h + 2), min_x - 1, min_y - 1)
    cells = {c for c in ring if 0 <= c[0] < grid and 0 <= c[1] < grid}
    return Design("ring around the existing blocks", cells)


def _size(text: str, default: tuple[int, int], square: bool, grid: int) -> tuple[int, int]:
    if match := _BY.search(text):
        return int(match.group(1)), int(match.group(2))
    if match := _SIZE.search(text):
        n = int(match.group(1) or match.group(2))
        return (n, n) if square else (n, max(1, n // 2))
    if _LARGEST.search(text):
        return grid, grid
    w, h = default
    if re.search(r"\b(small|tiny|little)\b", text):
        w, h = max(1, w - 2), max(1, h - 2)
    elif re.search(r"\b(large|big)\b", text):
        w, h = w + 2, h + 2
    return min(w, grid), min(h, grid)


def _position(text: str, w: int, h: int, grid: int) -> tuple[int, int]:
    """Bottom-left corner of the design's box; centred unless the request says otherwise."""
    x, y = (grid - w) // 2, (grid - h) // 2
    if re.search(r"\bleft\b", text):
        x = 0
    elif re.search(r"\bright\b", text):
        x = grid - w
    if re.search(r"\b(top|upper)\b", text):
        y = grid - h
    elif re.search(r"\b(bottom|lower)\b", text):
        y = 0
    return x, y


def replan(design: Design, placed: Cells, grid: int, previous: Cells) -> tuple[str, Cells]:
    """Lay the design out again around the blocks already placed. Returns a reason and the new
    target: the rotation, reflection and shift of the design that keeps the most placed blocks."""
    how, target = relayout(design.cells, placed, grid, previous)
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


def plan_answer(
    request: str, grid: int, occupied: Iterable[Cell], replanning: bool, previous_target: Iterable[Cell]
) -> dict[str, object]:
    """The offline planner's answer, in the shape a model is asked for (see prompt.PLAN_SCHEMA)."""
    placed = set(occupied)
    design = design_for(request, grid, placed)
    if replanning:
        reasoning, target = replan(design, placed, grid, set(previous_target))
    else:
        reasoning, target = f"drew {design.title} from the offline vocabulary", design.cells
    return {
        "title": design.title,
        "new_cells": [list(c) for c in build_order(target - placed)],
        "existing_cells_used": [list(c) for c in build_order(target & placed)],
        "reasoning": reasoning,
        "recoverable": True,
    }
