"""Asking a backend for a plan until it gives a valid one: prompt, validate, reprompt with the
specific errors, up to a limit. Every call, failure and repair is counted."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from llmdrone.actors.planner.backends import Answer, PlannerBackend, PlanningError
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.prompt import SYSTEM, PlanDraft, PlanningContext, user_message
from llmdrone.actors.planner.validate import Problem, read_answer

SYSTEM_SHA256 = hashlib.sha256(SYSTEM.encode()).hexdigest()


@dataclass
class PlanningStats:
    calls: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    cost_usd: float = 0.0
    """From the token counts and the config's prices; 0 for models it has no price for."""
    latencies_s: list[float] = field(default_factory=list)
    failures: Counter[str] = field(default_factory=Counter)
    repairs: Counter[str] = field(default_factory=Counter)


@dataclass(frozen=True)
class Exchange:
    """One prompt and its answer, for whoever records them."""

    backend: str
    prompt: str
    answer: Answer
    latency_s: float


class Planner:
    def __init__(
        self,
        backend: PlannerBackend,
        config: PlannerConfig | None = None,
        on_exchange: Callable[[Exchange], None] | None = None,
    ) -> None:
        self.backend = backend
        self.config = config or PlannerConfig()
        self.stats = PlanningStats()
        self._on_exchange = on_exchange

    def plan(self, ctx: PlanningContext) -> PlanDraft:
        """A valid plan for the context, or PlanningError naming what was wrong with each try."""
        problems: list[Problem] = []
        attempts = self.config.max_repairs + 1
        for _ in range(attempts):
            asked = dataclasses.replace(ctx, feedback=_feedback(problems)) if problems else ctx
            prompt = user_message(asked)
            start = time.perf_counter()
            answer = self.backend.ask(SYSTEM, prompt, asked)
            latency = time.perf_counter() - start
            self._count(answer, latency)
            if self._on_exchange:
                self._on_exchange(Exchange(self.backend.name, prompt, answer, latency))
            checked = read_answer(answer.content, ctx.grid, ctx.occupied, strict=self.config.strict)
            self.stats.repairs.update(checked.repairs)
            self.stats.failures.update(p.kind for p in checked.problems)
            if checked.ok:
                assert checked.draft is not None
                if not checked.draft.recoverable:
                    raise PlanningError(
                        f"the planner says the design cannot be recovered: {checked.draft.reasoning}"
                    )
                return checked.draft
            problems = checked.problems
        raise PlanningError(
            f"no valid plan after {attempts} tries; the last answer had "
            + "; ".join(str(p) for p in problems)
        )

    def _count(self, answer: Answer, latency: float) -> None:
        self.stats.calls += 1
        self.stats.input_tokens += answer.input_tokens
        self.stats.output_tokens += answer.output_tokens
        self.stats.latencies_s.append(latency)
        price = self.config.prices.get(answer.model)
        if price is not None:
            self.stats.cost_usd += (
                answer.input_tokens * price.input_per_mtok + answer.output_tokens * price.output_per_mtok
            ) / 1e6


def _feedback(problems: list[Problem]) -> str:
    lines = [f"- {p}" for p in problems]
    return "\n".join([*lines, "Answer again with a corrected plan that follows the rules and the schema."])
