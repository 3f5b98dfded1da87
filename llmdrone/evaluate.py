"""`llmdrone eval plans`: score a planner on a suite of design requests.

A suite is JSONL, one case per line: ``{"id", "grid", "request", "existing": [[x, y], ...],
"expected": [[x, y], ...]}``. ``expected`` lists every cell of the finished design, existing
blocks it keeps included. Two IoUs are reported:

- ``iou_new``, as the paper computes it: the planned new cells against the expected cells that
  are not already occupied;
- ``iou_with_existing``: the pad after the build (existing blocks plus planned cells) against the
  pad as it should be (existing blocks plus expected cells).

A plan that stays invalid after its repairs scores 0 on both (with repair off, one that needed a
repair is invalid). Variances are reported two ways: ``iou_variance_per_case_mean``, the mean over
cases of each case's variance across its trials, as the paper reports it, and
``iou_variance_pooled``, the variance of every trial's IoU together. Latency is per model call
(``call_latency_*``, retries each on their own) and per plan (``plan_latency_*``, every answered
call of a plan summed); retries (HTTP requests sent again) and reprompts (asking again after an
invalid answer) are counted apart.
"""

from __future__ import annotations

import functools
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

from llmdrone.actors.planner.backends import PlannerBackend, PlanningError, make_backend
from llmdrone.actors.planner.config import PlannerConfig, PromptVariant
from llmdrone.actors.planner.planning import Planner
from llmdrone.actors.planner.prompt import PlanningContext
from llmdrone.actors.planner.scene import iou
from llmdrone.base.errors import LlmDroneError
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
    plan_latency_s: float
    """Of the attempts that got an answer, summed; back-off waits are not in it."""
    call_latencies_s: list[float]
    """Of each attempt that got an answer."""
    calls: int
    attempts: int
    retries: int
    """HTTP requests sent again after a failed one."""
    reprompts: int
    """Asks again after an invalid answer, each one of the repairs that max_repairs bounds."""
    input_tokens: int
    output_tokens: int
    cache_read_tokens: int
    cache_write_tokens: int
    cost_usd: float
    unpriced: list[str]
    """Models that answered with no price in the config: their cost is not in cost_usd."""
    failures: dict[str, int]
    repairs: dict[str, int]
    """What validation fixed in the answers (merged_split, dropped_occupied)."""
    error: str = ""


@dataclass
class CaseResult:
    id: str
    request: str
    grid: int
    trials: list[Trial] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "request": self.request,
            **measures(self.trials),
            "iou_variance": statistics.pvariance(t.iou_new for t in self.trials),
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
        plan_latency_s=sum(stats.latencies_s),
        call_latencies_s=stats.latencies_s,
        calls=stats.calls,
        attempts=len(stats.attempts),
        retries=stats.retries,
        reprompts=stats.reprompts,
        **stats.totals(),  # type: ignore[arg-type]
        unpriced=sorted(stats.unpriced),
        failures=dict(stats.failures),
        repairs=dict(stats.repairs),
        error=error,
    )


def evaluate_variants(
    cases: list[Case],
    planner: str,
    config: PlannerConfig,
    variants: list[PromptVariant],
    trials: int,
    out_dir: Path,
    out: TextIO = sys.stderr,
) -> list[dict[str, Any]]:
    """Every case under each prompt variant, written to out_dir, or with more than one variant to
    a folder a variant and a comparison beside them; the summary of each variant."""
    summaries = []
    for variant in variants:
        asked = msgspec.structs.replace(config, prompt=variant)
        if len(variants) > 1:
            print(f"prompt {variant}:", file=out, flush=True)
        results = evaluate(cases, functools.partial(make_backend, planner, asked), asked, trials, out)
        folder = out_dir / variant if len(variants) > 1 else out_dir
        summaries.append(write_outputs(results, cases, planner, folder, asked))
    if len(variants) > 1:
        write_comparison(summaries, out_dir)
    return summaries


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


TOKENS = ("input_tokens", "output_tokens", "cache_read_tokens", "cache_write_tokens")


def measures(trials: list[Trial]) -> dict[str, Any]:
    """What a case's trials, or every trial of a run, come to."""
    calls = [s for t in trials for s in t.call_latencies_s]
    plans = [t.plan_latency_s for t in trials]
    failures: Counter[str] = Counter()
    repairs: Counter[str] = Counter()
    for t in trials:
        failures.update(t.failures)
        repairs.update(t.repairs)
    return {
        "mean_iou": statistics.fmean(t.iou_new for t in trials),
        "mean_iou_with_existing": statistics.fmean(t.iou_with_existing for t in trials),
        "validity_rate": statistics.fmean(t.valid for t in trials),
        "failures": dict(failures),
        "repairs": dict(repairs),
        "retries": sum(t.retries for t in trials),
        "reprompts": sum(t.reprompts for t in trials),
        "call_latency_p50_s": _percentile(calls, 0.5),
        "call_latency_p95_s": _percentile(calls, 0.95),
        "plan_latency_p50_s": _percentile(plans, 0.5),
        "plan_latency_p95_s": _percentile(plans, 0.95),
        **{kind: sum(getattr(t, kind) for t in trials) for kind in TOKENS},
        "attempts": sum(t.attempts for t in trials),
        "cost_usd": sum(t.cost_usd for t in trials),
        "unpriced": sorted({m for t in trials for m in t.unpriced}),
    }


def overall(results: list[CaseResult], planner: str, config: PlannerConfig | None = None) -> dict[str, Any]:
    config = config or PlannerConfig()
    trials = [t for r in results for t in r.trials]
    return {
        "planner": planner,
        "prompt": config.prompt,
        "repair": config.repair,
        "cases": len(results),
        "trials_per_case": len(results[0].trials) if results else 0,
        **measures(trials),
        "iou_variance_per_case_mean": statistics.fmean(
            statistics.pvariance(t.iou_new for t in r.trials) for r in results
        ),
        "iou_variance_pooled": statistics.pvariance(t.iou_new for t in trials),
    }


def write_outputs(
    results: list[CaseResult], cases: list[Case], planner: str, out_dir: Path, config: PlannerConfig
) -> dict[str, Any]:
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = overall(results, planner, config)
    document = {
        **summary,
        "per_case": [{**r.summary(), "trials": [asdict(t) for t in r.trials]} for r in results],
    }
    (out_dir / "results.json").write_text(json.dumps(document, indent=1))
    rows = [
        f"# Planner evaluation: {_label(summary, 'prompt ' + summary['prompt'])}",
        "",
        f"Mean IoU {summary['mean_iou']:.3f}, variance {summary['iou_variance_per_case_mean']:.4f} "
        f"(a case's across its trials, the mean over cases; {summary['iou_variance_pooled']:.4f} over "
        f"every trial together); with existing blocks {summary['mean_iou_with_existing']:.3f}; valid "
        f"{summary['validity_rate']:.0%}; a model call's latency p50 "
        f"{summary['call_latency_p50_s'] * 1000:.1f} ms, p95 {summary['call_latency_p95_s'] * 1000:.1f} ms; "
        f"{summary['attempts']} requests, {summary['retries']} of them retries; "
        f"{summary['reprompts']} reprompts; {summary['input_tokens']} tokens in, "
        f"{summary['output_tokens']} out, {summary['cache_read_tokens']} read from the cache and "
        f"{summary['cache_write_tokens']} written to it; ${summary['cost_usd']:.4f}"
        + (f" (no price for {', '.join(summary['unpriced'])})." if summary["unpriced"] else "."),
        "",
        *_header(f"case | request | IoU | variance | IoU with existing | valid | {COSTS}"),
    ]
    for r in results:
        s = r.summary()
        request = s["request"].replace("|", "\\|")
        rows.append(
            f"| {s['id']} | {request} | {s['mean_iou']:.2f} | {s['iou_variance']:.3f} | "
            f"{s['mean_iou_with_existing']:.2f} | {s['validity_rate']:.0%} | {_costs(s)} |"
        )
    (out_dir / "results.md").write_text("\n".join(rows) + "\n")
    by_id = {c.id: c for c in cases}
    for r in results:
        _draw_case(by_id[r.id], r, out_dir / "cases" / f"{r.id}.png")
    return summary


COSTS = "call p50 (ms) | call p95 (ms) | retries | reprompts | tokens in | tokens out | cost ($)"
"""Columns of every results table; tokens in count what was read from and written to the cache."""


def _header(columns: str) -> list[str]:
    return [f"| {columns} |", "|" + "---|" * (columns.count("|") + 1)]


def _costs(s: dict[str, Any]) -> str:
    tokens_in = s["input_tokens"] + s["cache_read_tokens"] + s["cache_write_tokens"]
    return (
        f"{s['call_latency_p50_s'] * 1000:.1f} | {s['call_latency_p95_s'] * 1000:.1f} | {s['retries']} | "
        f"{s['reprompts']} | {tokens_in} | {s['output_tokens']} | {s['cost_usd']:.4f}"
    )


def _label(summary: dict[str, Any], prompt: str) -> str:
    repair = "" if summary["repair"] else ", repair off"
    return f"{summary['planner']}{repair}, {prompt}"


def write_comparison(summaries: list[dict[str, Any]], out_dir: Path) -> None:
    """results.json and results.md that set the prompt variants' results side by side; each
    variant's own are in its folder."""
    (out_dir / "results.json").write_text(json.dumps({"variants": summaries}, indent=1))
    rows = [
        f"# Planner evaluation: {_label(summaries[0], 'prompt variants on the same cases')}",
        "",
        *_header(f"prompt | mean IoU | variance (per case, mean) | variance (pooled) | valid | {COSTS}"),
    ]
    for s in summaries:
        rows.append(
            f"| [{s['prompt']}]({s['prompt']}/results.md) | {s['mean_iou']:.3f} | "
            f"{s['iou_variance_per_case_mean']:.4f} | {s['iou_variance_pooled']:.4f} | "
            f"{s['validity_rate']:.0%} | {_costs(s)} |"
        )
    (out_dir / "results.md").write_text("\n".join(rows) + "\n")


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
