"""The offline planner: deterministic, instant, no API key. It reads a small documented vocabulary
(listed in the README) and says so clearly when a request is outside it."""

from __future__ import annotations

import re
from dataclasses import dataclass

from llmdrone.actors.planner.layout import bounds, relayout, shifted
from llmdrone.actors.planner.shapes import SHAPES, Cells, Shape

NUMBER_WORDS = {
    w: i
    for i, w in enumerate(
        [
            "zero",
            "one",
            "two",
            "three",
            "four",
            "five",
            "six",
            "seven",
            "eight",
            "nine",
            "ten",
            "eleven",
            "twelve",
            "thirteen",
            "fourteen",
            "fifteen",
            "sixteen",
            "seventeen",
            "eighteen",
            "nineteen",
            "twenty",
        ]
    )
}
_CELL = re.compile(r"\(\s*(-?\d+)\s*,\s*(-?\d+)\s*\)")
_BY = re.compile(r"\b(\d+)\s*(?:by|x)\s*(\d+)\b")
_SIZE = re.compile(r"\b(?:size|side|of side|width)\s+(\d+)\b|\b(\d+)\s+(?:cells?\s+)?wide\b")


class NotUnderstood(ValueError):
    """A request outside the offline planner's vocabulary, or one that cannot fit the grid."""


@dataclass(frozen=True)
class Design:
    title: str
    cells: Cells


def _normalise(text: str) -> str:
    text = text.lower().replace("\u00d7", "x").replace("-", " ")
    for word, value in NUMBER_WORDS.items():
        text = re.sub(rf"\b{word}\b", str(value), text)
    return re.sub(r"\s+", " ", text).strip()


def design_for(request: str, grid: int) -> Design:
    """The cells a request asks for, placed on a ``grid x grid`` pad."""
    text = _normalise(request)
    explicit = [(int(x), int(y)) for x, y in _CELL.findall(text)]
    name, shape = _find_shape(text)
    if shape is None:
        if explicit:
            return Design("explicit cells", _inside(set(explicit), grid, request))
        raise NotUnderstood(
            f"the offline planner does not understand {request!r}. It knows these shapes: "
            + ", ".join(SHAPES)
            + "; sizes such as '3 by 3' or 'largest'; positions such as 'top right' or "
            "'centred'; and explicit cells such as '(2, 3)'. Use an LLM planner for anything else."
        )
    rest = text
    for word in shape.words:
        rest = rest.replace(word, " ")
    w, h = _size(rest, shape, grid)
    if w > grid or h > grid:
        raise NotUnderstood(f"a {w} by {h} {name} does not fit on a {grid}x{grid} grid")
    cells = shape.draw(w, h)
    if explicit:
        dx, dy = explicit[0]
    else:
        dx, dy = _position(rest, w, h, grid)
    title = f"{w} by {h} {name}" if name not in ("smiley face", "heart") else name
    return Design(title, _inside(shifted(cells, dx, dy), grid, request))


def _find_shape(text: str) -> tuple[str, Shape] | tuple[None, None]:
    for name, shape in SHAPES.items():
        if any(re.search(rf"\b{re.escape(word)}", text) for word in shape.words):
            return name, shape
    return None, None


def _size(text: str, shape: Shape, grid: int) -> tuple[int, int]:
    if match := _BY.search(text):
        return int(match.group(1)), int(match.group(2))
    if match := _SIZE.search(text):
        n = int(match.group(1) or match.group(2))
        return (n, n) if shape.square_box else (n, max(1, n // 2))
    if re.search(r"\b(largest|biggest|as large as|as big as|fill|whole|entire)\b", text):
        return grid, grid
    w, h = shape.default_size
    if re.search(r"\b(small|tiny|little)\b", text):
        w, h = max(1, w - 2), max(1, h - 2)
    elif re.search(r"\b(large|big)\b", text):
        w, h = w + 2, h + 2
    return min(w, grid), min(h, grid)


def _position(text: str, w: int, h: int, grid: int) -> tuple[int, int]:
    """Bottom-left corner of the design's box; centred unless the request says otherwise."""
    x, y = (grid - w) // 2, (grid - h) // 2
    if re.search(r"\b(left)\b", text):
        x = 0
    elif re.search(r"\b(right)\b", text):
        x = grid - w
    if re.search(r"\b(top|upper)\b", text):
        y = grid - h
    elif re.search(r"\b(bottom|lower)\b", text):
        y = 0
    return x, y


def _inside(cells: Cells, grid: int, request: str) -> Cells:
    outside = sorted(c for c in cells if not (0 <= c[0] < grid and 0 <= c[1] < grid))
    if outside:
        raise NotUnderstood(f"{request!r} needs cells off the {grid}x{grid} grid: {outside}")
    return cells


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
        return (
            f"continuing as planned; {kept} of {len(placed)} placed blocks fit the design",
            target,
        )
    return (
        f"re-laid the design out {where} so that it keeps {kept} of {len(placed)} placed blocks",
        target,
    )
