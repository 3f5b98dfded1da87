"""`llmdrone planner check`: one small real request, twice, with the user's key and config. It
shows the model that answered, whether its answer format and prompt caching work, the latency
of each attempt and the cost: the first thing to run on a machine that has a key."""

from __future__ import annotations

from dataclasses import dataclass, field

from llmdrone.actors.planner.backends import make_backend
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.errors import PlanningError
from llmdrone.actors.planner.planning import Exchange, Planner
from llmdrone.actors.planner.prompt import PlanningContext

REQUEST = PlanningContext("a single block in the centre", 3)
EXPECTED = [(1, 1)]


@dataclass
class CheckReport:
    ok: bool
    lines: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return "\n".join(self.lines)


def check(planner_name: str, config: PlannerConfig) -> CheckReport:
    exchanges: list[Exchange] = []
    report = CheckReport(ok=False)
    say = report.lines.append
    try:
        backend = make_backend(planner_name, config)
    except PlanningError as exc:
        say(f"cannot start the {planner_name} planner: {exc}")
        return report
    planner = Planner(backend, config, on_exchange=exchanges.append)
    say(f"planner {planner_name}, {_describe(backend)}")
    cells = []
    for number in (1, 2):
        try:
            cells = [tuple(c) for c in planner.plan(REQUEST).new_cells]
        except PlanningError as exc:
            say(f"request {number} failed: {exc}")
            return report
    stats = planner.stats
    first, last = exchanges[0], exchanges[-1]
    say(f"answered by {last.answer.model}; the plan is {'as expected' if cells == EXPECTED else cells}")
    write, read = first.answer.usage.cache_write_tokens, last.answer.usage.cache_read_tokens
    if read:
        say(f"prompt caching works: {write} tokens written on the first request, {read} read on the second")
    else:
        say(
            f"prompt caching did not happen: {write} tokens written, none read back. The model's minimum "
            "cacheable prefix may be longer than the system prompt, or the service does not cache"
        )
    latencies = ", ".join(f"{a.latency_s:.2f} s ({a.outcome})" for a in stats.attempts)
    say(f"{len(stats.attempts)} requests: {latencies}; {stats.waited_s:.1f} s of back-off")
    usage = stats.usage
    cost = (
        f"${stats.cost_usd:.5f}" if not stats.unpriced else f"unknown (no price for {sorted(stats.unpriced)})"
    )
    say(
        f"tokens: {usage.input_tokens} in, {usage.output_tokens} out, {usage.cache_read_tokens} read from "
        f"and {usage.cache_write_tokens} written to the cache; cost {cost}"
    )
    report.ok = cells == EXPECTED
    return report


def _describe(backend: object) -> str:
    settings = getattr(backend, "settings", None)
    model = getattr(settings, "model", "?")
    fmt = getattr(backend, "format", None) or getattr(backend, "output", None) or "plan"
    where = getattr(backend, "base_url", "") or getattr(settings, "base_url", "") or "the provider's API"
    return f"model {model} at {where}, answer format {fmt}"
