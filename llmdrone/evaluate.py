"""`llmdrone eval plans`: score a planner on a suite of design requests.

A suite is JSONL, one case per line: ``{"id", "grid", "request", "existing": [[x, y], ...],
"expected": [[x, y], ...]}``. ``expected`` lists every cell of the finished design, existing
blocks it keeps included. Two IoUs are reported:

- ``iou_new``, as the paper computes it: the planned new cells against the expected cells that
  are not already occupied;
- ``iou_with_existing``: the pad after the build (existing blocks plus planned cells) against the
  pad as it should be (existing blocks plus expected cells).

A plan that stays invalid after its repairs scores 0 on both.
"""

from __future__ import annotations

import json
import statistics
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

import msgspec
from matplotlib.figure import Figure

from llmdrone.actors.planner.backends import PlannerBackend, PlanningError
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.planning import Planner
from llmdrone.actors.planner.prompt import PlanningContext
from llmdrone.actors.planner.scene import iou
from llmdrone.errors import LlmDroneError
from llmdrone.gridplot import draw_grid, fill_cells
from llmdrone.schemas.messages import Cell


class Case(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    id: str
    grid: int
    request: str
    expected: list[Cell]
    existing: list[Cell] = msgspec.field(default_factory=list)


class SuiteError(LlmDroneError):
    pass


def load_suite(path: Path) -> list[Case]:
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise SuiteError(f"cannot read suite {path}: {exc}") from exc
    cases = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            case = msgspec.json.decode(line, type=Case)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise SuiteError(f"{path}:{number}: not a valid case: {exc}") from exc
        bad = [c for c in [*case.expected, *case.existing] if not (min(c) >= 0 and max(c) < case.grid)]
        if bad:
            raise SuiteError(f"{path}:{number}: case {case.id!r} has cells off its grid: {bad}")
        cases.append(case)
    ids = Counter(c.id for c in cases)
    if twice := [i for i, n in ids.items() if n > 1]:
        raise SuiteError(f"{path}: case ids used more than once: {twice}")
    if not cases:
        raise SuiteError(f"{path} holds no cases")
    return cases


@dataclass
class Trial:
    valid: bool
    iou_new: float
    iou_with_existing: float
    planned: list[Cell]
    latency_s: float
    """Of the attempts that got an answer, summed; back-off waits are not in it."""
    calls: int
    attempts: int
    input_tokens: int
    output_tokens: int
    cache_read_tokens: int
    cache_write_tokens: int
    cost_usd: float
    failures: dict[str, int]
    repairs: dict[str, int]
    error: str = ""


@dataclass
class CaseResult:
    id: str
    request: str
    grid: int
    trials: list[Trial] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        ious = [t.iou_new for t in self.trials]
        return {
            "id": self.id,
            "request": self.request,
            "mean_iou": statistics.fmean(ious),
            "iou_variance": statistics.pvariance(ious),
            "mean_iou_with_existing": statistics.fmean(t.iou_with_existing for t in self.trials),
            "validity_rate": statistics.fmean(t.valid for t in self.trials),
            "errors": sorted({t.error for t in self.trials if t.error}),
        }


def run_case(case: Case, backend: PlannerBackend, config: PlannerConfig) -> Trial:
    planner = Planner(backend, config)
    existing = set(case.existing)
    expected = set(case.expected)
    error, planned = "", []
    try:
        draft = planner.plan(PlanningContext(case.request, case.grid, occupied=tuple(case.existing)))
        planned = list(draft.new_cells)
    except PlanningError as exc:
        error = str(exc)
    stats = planner.stats
    valid = not error
    return Trial(
        valid=valid,
        iou_new=iou(planned, expected - existing) if valid else 0.0,
        iou_with_existing=iou(existing | set(planned), existing | expected) if valid else 0.0,
        planned=planned,
        latency_s=sum(stats.latencies_s),
        calls=stats.calls,
        attempts=len(stats.attempts),
        **stats.totals(),  # type: ignore[arg-type]
        failures=dict(stats.failures),
        repairs=dict(stats.repairs),
        error=error,
    )


def evaluate(
    cases: list[Case],
    make: Callable[[], PlannerBackend],
    config: PlannerConfig,
    trials: int,
    out: TextIO = sys.stderr,
) -> list[CaseResult]:
    backend = make()
    results = []
    for number, case in enumerate(cases, 1):
        result = CaseResult(case.id, case.request, case.grid)
        for _ in range(trials):
            result.trials.append(run_case(case, backend, config))
        s = result.summary()
        note = f"  ({s['errors'][0][:80]})" if s["errors"] else ""
        print(f"[{number}/{len(cases)}] {case.id}: IoU {s['mean_iou']:.2f}{note}", file=out, flush=True)
        results.append(result)
    return results


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else 0.0


def overall(results: list[CaseResult], planner: str) -> dict[str, Any]:
    trials = [t for r in results for t in r.trials]
    ious = [t.iou_new for t in trials]
    latencies = [t.latency_s for t in trials]
    failures: Counter[str] = Counter()
    repairs: Counter[str] = Counter()
    for t in trials:
        failures.update(t.failures)
        repairs.update(t.repairs)
    return {
        "planner": planner,
        "cases": len(results),
        "trials_per_case": len(results[0].trials) if results else 0,
        "mean_iou": statistics.fmean(ious),
        "iou_variance": statistics.pvariance(ious),
        "mean_iou_with_existing": statistics.fmean(t.iou_with_existing for t in trials),
        "validity_rate": statistics.fmean(t.valid for t in trials),
        "failures": dict(failures),
        "repairs": dict(repairs),
        "latency_p50_s": _percentile(latencies, 0.5),
        "latency_p95_s": _percentile(latencies, 0.95),
        "input_tokens": sum(t.input_tokens for t in trials),
        "output_tokens": sum(t.output_tokens for t in trials),
        "cache_read_tokens": sum(t.cache_read_tokens for t in trials),
        "cache_write_tokens": sum(t.cache_write_tokens for t in trials),
        "attempts": sum(t.attempts for t in trials),
        "cost_usd": sum(t.cost_usd for t in trials),
    }


def write_outputs(
    results: list[CaseResult], cases: list[Case], planner: str, out_dir: Path
) -> dict[str, Any]:
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = overall(results, planner)
    document = {
        **summary,
        "per_case": [{**r.summary(), "trials": [asdict(t) for t in r.trials]} for r in results],
    }
    (out_dir / "results.json").write_text(json.dumps(document, indent=1))
    rows = [
        f"# Planner evaluation: {planner}",
        "",
        f"Mean IoU {summary['mean_iou']:.3f} (variance {summary['iou_variance']:.4f}); with existing blocks "
        f"{summary['mean_iou_with_existing']:.3f}; valid {summary['validity_rate']:.0%}; latency p50 "
        f"{summary['latency_p50_s'] * 1000:.1f} ms, p95 {summary['latency_p95_s'] * 1000:.1f} ms; "
        f"{summary['input_tokens']} tokens in, {summary['output_tokens']} out, "
        f"{summary['cache_read_tokens']} read from the cache and {summary['cache_write_tokens']} "
        "written to it; "
        f"{summary['attempts']} requests; ${summary['cost_usd']:.4f}.",
        "",
        "| case | request | IoU | variance | IoU with existing | valid |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        s = r.summary()
        request = s["request"].replace("|", "\\|")
        rows.append(
            f"| {s['id']} | {request} | {s['mean_iou']:.2f} | {s['iou_variance']:.3f} | "
            f"{s['mean_iou_with_existing']:.2f} | {s['validity_rate']:.0%} |"
        )
    (out_dir / "results.md").write_text("\n".join(rows) + "\n")
    by_id = {c.id: c for c in cases}
    for r in results:
        _draw_case(by_id[r.id], r, out_dir / "cases" / f"{r.id}.png")
    return summary


def _draw_case(case: Case, result: CaseResult, png: Path) -> None:
    png.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(5.6, 3.2))
    expected_ax, planned_ax = fig.subplots(1, 2)
    draw_grid(expected_ax, case.grid, "expected")
    fill_cells(expected_ax, case.expected, "#9ecae1")
    fill_cells(expected_ax, case.existing, "#636363", inset=0.3)
    trial = result.trials[0]
    draw_grid(planned_ax, case.grid, f"planned, IoU {trial.iou_new:.2f}" if trial.valid else "no valid plan")
    fill_cells(planned_ax, trial.planned, "#31a354")
    fill_cells(planned_ax, case.existing, "#636363", inset=0.3)
    fig.suptitle(case.request, fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=90)


def default_out_dir() -> Path:
    return Path("runs") / f"eval-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
