"""Checks a model's plan before a drone acts on it, repairing what is safe to repair."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from llmdrone.actors.planner.prompt import PlanDraft
from llmdrone.schemas.messages import Cell


@dataclass(frozen=True)
class Problem:
    kind: str
    """One of: out_of_bounds, duplicate, empty_plan."""
    detail: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.detail}"


def check(draft: PlanDraft, grid: int, occupied: Iterable[Cell]) -> tuple[PlanDraft, list[Problem]]:
    """Drop new cells that are already occupied, then list what is still wrong."""
    taken = set(occupied)
    new = [tuple(c) for c in draft.new_cells]
    repaired = PlanDraft(
        title=draft.title,
        new_cells=[c for c in new if c not in taken],  # type: ignore[misc]
        existing_cells_used=[tuple(c) for c in draft.existing_cells_used if tuple(c) in taken],  # type: ignore[misc]
        reasoning=draft.reasoning,
    )
    problems = []
    outside = [c for c in repaired.new_cells if not (0 <= c[0] < grid and 0 <= c[1] < grid)]
    if outside:
        problems.append(Problem("out_of_bounds", f"cells {outside} are off the {grid}x{grid} grid"))
    seen: set[Cell] = set()
    duplicates = [c for c in repaired.new_cells if c in seen or seen.add(c)]  # type: ignore[func-returns-value]
    if duplicates:
        problems.append(Problem("duplicate", f"cells {duplicates} are listed more than once"))
    if not repaired.new_cells and not repaired.existing_cells_used:
        problems.append(Problem("empty_plan", "the plan places no blocks"))
    return repaired, problems
