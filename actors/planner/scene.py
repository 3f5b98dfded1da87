"""The current scene as the paper's 'o'/'x' text grid, and the overlap score of two designs."""

from __future__ import annotations

from collections.abc import Iterable

from llmdrone.schemas.messages import Cell


def render_scene(grid: int, occupied: Iterable[Cell]) -> str:
    """An 'x' per block and an 'o' per free cell: top row first, row labels on the left, column
    labels along the bottom, so that (0, 0) is the bottom-left character."""
    filled = set(occupied)
    width = len(str(grid - 1))
    rows = []
    for y in reversed(range(grid)):
        marks = " ".join(f"{'x' if (x, y) in filled else 'o':>{width}}" for x in range(grid))
        rows.append(f"{y:>{width}} | {marks}")
    labels = " ".join(f"{x:>{width}}" for x in range(grid))
    rows.append(f"{'':>{width}}   {labels}")
    return "\n".join(rows)


def iou(a: Iterable[Cell], b: Iterable[Cell]) -> float:
    """Intersection over union of two sets of cells; two empty designs agree fully."""
    sa, sb = set(a), set(b)
    union = sa | sb
    return len(sa & sb) / len(union) if union else 1.0
