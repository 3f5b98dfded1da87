"""Drawing a pad's cells with matplotlib, for build reports and planner evaluations."""

from __future__ import annotations

from collections.abc import Iterable

import matplotlib

matplotlib.use("Agg")
from matplotlib.axes import Axes
from matplotlib.patches import Rectangle

from llmdrone.schemas.messages import Cell


def draw_grid(ax: Axes, grid: int, title: str) -> None:
    """An empty ``grid x grid`` pad, (0, 0) at the bottom left."""
    ax.set_xlim(0, grid)
    ax.set_ylim(0, grid)
    ax.set_aspect("equal")
    ax.set_xticks(range(grid + 1))
    ax.set_yticks(range(grid + 1))
    ax.tick_params(labelbottom=False, labelleft=False, length=0)
    ax.grid(True, color="#cccccc", linewidth=0.8)
    ax.set_title(title, fontsize=9, wrap=True)


def fill_cells(ax: Axes, cells: Iterable[Cell], colour: str, inset: float = 0.08) -> None:
    for x, y in cells:
        ax.add_patch(Rectangle((x + inset, y + inset), 1 - 2 * inset, 1 - 2 * inset, color=colour))
