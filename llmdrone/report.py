"""A build's report, read back from its MCAP recording: a PNG of the first plan, every replan with
its cause, and the final structure, each drawn as the pad's grid; and a markdown summary with the
same and a timeline of pickups and drop-offs. This is the one report path: `llmdrone report` and
`llmdrone demo` both write it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from llmdrone.actors.planner.scene import render_scene
from llmdrone.gridplot import draw_grid, fill_cells
from llmdrone.recorder.mcapfile import RecordingError, read_messages
from llmdrone.schemas.messages import BuildResult, Cell, CellState, DroneEvent, Observation, Plan

PLANNED = "#9ecae1"
PLACED = "#31a354"
STRAY = "#de2d26"


@dataclass
class BuildRecord:
    plans: list[Plan] = field(default_factory=list)
    observations: list[Observation] = field(default_factory=list)
    events: list[DroneEvent] = field(default_factory=list)
    result: BuildResult | None = None


def load_build(path: Path, build_id: str | None = None) -> BuildRecord:
    """The plans, observations and result of one build in a recording (the last one by default)."""
    builds: dict[str, BuildRecord] = {}
    for _, msg, _ in read_messages(path):
        if isinstance(msg, Plan | Observation | DroneEvent | BuildResult):
            record = builds.setdefault(msg.build_id, BuildRecord())
            if isinstance(msg, Plan):
                record.plans.append(msg)
            elif isinstance(msg, Observation):
                record.observations.append(msg)
            elif isinstance(msg, DroneEvent):
                record.events.append(msg)
            else:
                record.result = msg
    if not builds:
        raise RecordingError(f"{path} holds no build")
    if build_id is None:
        return list(builds.values())[-1]
    if build_id not in builds:
        raise RecordingError(f"{path} holds no build {build_id!r}; it has {', '.join(builds)}")
    return builds[build_id]


def _fill_placed(ax: Axes, placed: list[Cell], target: set[Cell]) -> None:
    """Blocks on the pad: green where the design wants them, red where it does not."""
    fill_cells(ax, [c for c in placed if c in target], PLACED, inset=0.2)
    fill_cells(ax, [c for c in placed if c not in target], STRAY, inset=0.2)


def write_report(path: Path, png: Path, build_id: str | None = None) -> BuildRecord:
    """Write ``png`` and, beside it, the markdown summary (same name, .md)."""
    record = load_build(path, build_id)
    if not record.plans:
        raise RecordingError(f"{path} holds no plan for the build")
    _draw(record, png)
    png.with_suffix(".md").write_text(markdown(record))
    return record


def markdown(record: BuildRecord) -> str:
    grid = record.plans[0].grid
    result = record.result
    lines = [f"# Build report: {result.request if result else record.plans[0].title!r}", ""]
    if result:
        lines += [
            f"- outcome: {'success' if result.ok else 'FAILED: ' + result.error}",
            f"- grid: {grid}x{grid}; placed {result.placed}, misplaced {result.misplaced}, "
            f"replanned {result.replans} time(s), in {result.elapsed_s:.1f} s",
            f"- final IoU against the last plan: {result.iou_final:.3f}; against the first plan: "
            f"{result.iou_first:.3f}",
            f"- planner calls: {result.planner_calls}; invalid answers: {result.plan_failures or 'none'}; "
            f"repairs: {result.plan_repairs or 'none'}",
            f"- final whole-pad check: {result.final_check or 'not made'}",
            f"- the pad as the build left it: {_pad_text(result.final_pad)}",
            *(
                []
                if result.replanning
                else ["- replanning was off: every cell of the first plan was flown, whatever landed where"]
            ),
            "",
        ]
    for plan in record.plans:
        heading = "First plan" if plan.revision == 0 else f"Replan {plan.revision}: {plan.cause}"
        lines += [
            f"## {heading}",
            "",
            f"{plan.title} ({plan.planner}): {plan.reasoning}",
            "",
            "```",
            render_scene(grid, plan.target),
            "```",
            "",
        ]
    if result:
        lines += ["## Final structure", "", "```", render_scene(grid, result.final_cells), "```", ""]
    lines += ["## Timeline", "", "| t (s) | action | event |", "|---|---|---|"]
    stamps = [e.stamp_ns for e in record.events] + [o.stamp_ns for o in record.observations]
    start = min(stamps, default=0)
    rows = [(e.stamp_ns, e.action_id, f"drone {e.phase}") for e in record.events]
    rows += [(o.stamp_ns, o.action_id, f"vision saw the block in {o.cell}") for o in record.observations]
    for stamp, action, text in sorted(rows):
        lines.append(f"| {(stamp - start) / 1e9:.1f} | {action} | {text} |")
    return "\n".join(lines) + "\n"


def _pad_text(pad: list[CellState]) -> str:
    """Blocks per cell, a stack's height after its cell: "(0, 1), (2, 1) x2"."""
    return ", ".join(f"{c.cell}" + (f" x{c.height}" if c.height > 1 else "") for c in pad) or "empty"


def _draw(record: BuildRecord, png: Path) -> None:
    grid = record.plans[0].grid
    panels = len(record.plans) + 1
    fig = Figure(figsize=(2.8 * panels, 3.4))
    axes = fig.subplots(1, panels, squeeze=False)
    for ax, plan in zip(axes[0], record.plans, strict=False):
        title = "Plan" if plan.revision == 0 else f"Replan {plan.revision}\n{plan.cause}"
        draw_grid(ax, grid, f"{title}\n{plan.title}")
        fill_cells(ax, plan.target, PLANNED)
        _fill_placed(ax, plan.occupied, set(plan.target))
    final_ax = axes[0][-1]
    result = record.result
    if result is None:
        draw_grid(final_ax, grid, "Final\n(no result recorded)")
    else:
        target = set(result.final_target)
        draw_grid(
            final_ax,
            grid,
            f"Final, IoU {result.iou_final:.2f}\n"
            + (f"vs first plan {result.iou_first:.2f}" if result.replanning else "replanning off"),
        )
        fill_cells(final_ax, result.final_target, PLANNED)
        _fill_placed(final_ax, result.final_cells, target)
    request = result.request if result else record.plans[0].title
    fig.suptitle(f"{request!r}: blue planned, green placed, red placed off the design", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
