"""Reading a model's answer into a plan a drone can act on: parse, repair what is safe to repair,
and name every remaining failure by its kind.

An answer with "steps" is a design program (program.py): it is compiled, and any compile error
goes back to the model as a problem to fix.

Repairs, each counted: a design split over several JSON objects is merged into one, and "new"
cells that are already occupied are dropped (unless strict, when they are a failure). With repair
off, each of them makes the answer invalid instead.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from llmdrone.actors.planner.draw import ProgramError, compile_program
from llmdrone.actors.planner.layout import build_order
from llmdrone.actors.planner.program import Program, decode_answer
from llmdrone.actors.planner.prompt import PlanDraft
from llmdrone.schemas.messages import Cell

FAILURES = (
    "unparseable",
    "schema_mismatch",
    "non_integer",
    "out_of_bounds",
    "duplicate",
    "overlaps_existing",
    "blocked",
    "empty_plan",
    "program_error",
)
CELL_FIELDS = ("new_cells", "existing_cells_used")
_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL)


@dataclass(frozen=True)
class Problem:
    kind: str
    """One of FAILURES."""
    detail: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.detail}"


@dataclass
class Checked:
    draft: PlanDraft | None
    problems: list[Problem] = field(default_factory=list)
    repairs: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.draft is not None and not self.problems


def read_answer(
    answer: str | dict[str, Any] | list[Any],
    grid: int,
    occupied: Iterable[Cell],
    *,
    strict: bool = False,
    repair: bool = True,
    blocked: Iterable[Cell] = (),
) -> Checked:
    """A model's answer (its text, or the arguments of its tool call) checked against the scene:
    cells that hold a block, and cells that are blocked (something is in the way), take none."""
    repairs: list[str] = []
    objects = _json_objects(answer) if isinstance(answer, str) else answer
    if isinstance(objects, dict):
        objects = [objects]
    objects = [o for o in objects if isinstance(o, dict)]  # prose may hold other JSON, like "[0, 0]"
    if not objects:
        return Checked(None, [Problem("unparseable", "the answer holds no JSON object")])
    if len(objects) > 1 and not repair:
        return Checked(None, [Problem("schema_mismatch", f"the design is split over {len(objects)} objects")])
    if len(objects) > 1:
        repairs.append("merged_split")
    if "steps" in objects[0]:
        return _check_program(_merge(objects, ("steps",)), grid, set(occupied), set(blocked), repairs)
    merged = _merge(objects, CELL_FIELDS)
    non_integer = _non_integer_cells(merged)
    if non_integer:
        return Checked(
            None, [Problem("non_integer", f"cells must be two whole numbers: {non_integer}")], repairs
        )
    try:
        draft = msgspec.convert(merged, PlanDraft)
    except msgspec.ValidationError as exc:
        return Checked(None, [Problem("schema_mismatch", str(exc))], repairs)
    return _check_cells(draft, grid, set(occupied), set(blocked), strict or not repair, repairs)


def _json_objects(text: str) -> list[Any]:
    """Every top-level JSON value in a text, looking inside code fences first."""
    fenced = _FENCE.findall(text)
    sources = fenced or [text]
    decoder = json.JSONDecoder()
    found: list[Any] = []
    for source in sources:
        i = 0
        while (start := _next_open(source, i)) != -1:
            try:
                value, end = decoder.raw_decode(source, start)
            except json.JSONDecodeError:
                i = start + 1
                continue
            found.extend(value if isinstance(value, list) else [value])
            i = end
    return found


def _next_open(text: str, start: int) -> int:
    positions = [p for p in (text.find("{", start), text.find("[", start)) if p != -1]
    return min(positions) if positions else -1


def _merge(objects: list[dict[str, Any]], lists: tuple[str, ...]) -> dict[str, Any]:
    """One design from a design split over several objects: cells (or steps) concatenated in order."""
    if len(objects) == 1:
        return objects[0]
    merged = dict(objects[0])
    for name in lists:
        merged[name] = [cell for o in objects for cell in (o.get(name) or [])]
    merged["reasoning"] = " ".join(str(o.get("reasoning", "")) for o in objects).strip()
    return merged


def _non_integer_cells(obj: dict[str, Any]) -> list[Any]:
    bad = []
    for name in CELL_FIELDS:
        cells = obj.get(name)
        if not isinstance(cells, list):
            continue
        for cell in cells:
            pair = isinstance(cell, list | tuple) and len(cell) == 2
            if pair and not all(isinstance(v, int) and not isinstance(v, bool) for v in cell):
                bad.append(cell)
    return bad


def _check_cells(
    draft: PlanDraft, grid: int, occupied: set[Cell], blocked: set[Cell], strict: bool, repairs: list[str]
) -> Checked:
    problems: list[Problem] = []
    new = [tuple(c) for c in draft.new_cells]
    for kind, repair, cells, why in (
        ("overlaps_existing", "dropped_occupied", occupied, "already hold a block"),
        ("blocked", "dropped_blocked", blocked, "are blocked: something is in the way"),
    ):
        taken = [c for c in new if c in cells]
        if taken and strict:
            problems.append(Problem(kind, f"cells {taken} {why}"))
        elif taken:
            repairs.append(repair)
            new = [c for c in new if c not in cells]
    outside = [c for c in new if not (0 <= c[0] < grid and 0 <= c[1] < grid)]
    if outside:
        problems.append(Problem("out_of_bounds", f"cells {outside} are off the {grid}x{grid} grid"))
    seen: set[tuple[int, ...]] = set()
    twice = []
    for c in new:
        if c in seen:
            twice.append(c)
        seen.add(c)
    if twice:
        problems.append(Problem("duplicate", f"cells {twice} are listed more than once"))
    existing = [tuple(c) for c in draft.existing_cells_used if tuple(c) in occupied]
    if not new and not existing and draft.recoverable:
        problems.append(Problem("empty_plan", "the plan places no blocks"))
    repaired = PlanDraft(
        title=draft.title,
        new_cells=new,  # type: ignore[arg-type]
        existing_cells_used=existing,  # type: ignore[arg-type]
        reasoning=draft.reasoning,
        recoverable=draft.recoverable,
    )
    return Checked(repaired, problems, repairs)


def _check_program(
    answer: dict[str, Any], grid: int, occupied: set[Cell], blocked: set[Cell], repairs: list[str]
) -> Checked:
    """A design program, compiled: its cells become the plan, new ones in build order. A program
    that does not fit the schema or cannot be drawn is a problem the model is told about."""
    try:
        program = decode_answer(answer)
    except msgspec.ValidationError as exc:
        return Checked(None, [Problem("schema_mismatch", str(exc))], repairs)
    if not program.recoverable:
        draft = PlanDraft(program.title, [], [], program.reasoning, recoverable=False)
        return Checked(draft, [], repairs)
    try:
        cells = compile_program(Program(title=program.title, steps=program.steps), grid, occupied)
    except ProgramError as exc:
        return Checked(None, [Problem("program_error", str(exc))], repairs)
    if cells & blocked:
        repairs.append("dropped_blocked")
    new = build_order(cells - occupied - blocked)
    draft = PlanDraft(program.title, new, sorted(cells & occupied), program.reasoning)
    problems = [] if new or cells & occupied else [Problem("empty_plan", "the plan places no blocks")]
    return Checked(draft, problems, repairs)
