"""Asking a backend for a plan until it gives a valid one: prompt, validate, reprompt with the
specific errors, up to a limit, all under one deadline. Every attempt, answer, failure and repair
is counted; a cut-off answer is never used, its token limit is raised once instead."""

from __future__ import annotations

import dataclasses
import hashlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from llmdrone.actors.planner.backends import Answer, PlannerBackend
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.errors import LlmRejected, PlanningError, RefusedAnswer, TruncatedAnswer
from llmdrone.actors.planner.llm import Attempt, Call, Deadline
from llmdrone.actors.planner.pricing import Usage, price_for
from llmdrone.actors.planner.prompt import PlanDraft, PlanningContext, user_message
from llmdrone.actors.planner.validate import Problem, read_answer


def system_sha256(backend: PlannerBackend) -> str:
    return hashlib.sha256(backend.system.encode()).hexdigest()


@dataclass
class PlanningStats:
    calls: int = 0
    """Answers received."""
    attempts: list[Attempt] = field(default_factory=list)
    """Every HTTP request, failed ones too, each with its own latency."""
    waited_s: float = 0.0
    """Back-off between attempts."""
    usage: Usage = field(default_factory=Usage)
    cost_usd: float = 0.0
    """From the token counts and the config's prices; 0 for models it has no price for."""
    unpriced: set[str] = field(default_factory=set)
    """Models that answered but have no price in the config."""
    failures: Counter[str] = field(default_factory=Counter)
    repairs: Counter[str] = field(default_factory=Counter)
    """What validation fixed in an answer (merged_split, dropped_occupied)."""
    reprompts: int = 0
    """Asks again after an invalid answer, with its errors."""
    retries: int = 0
    """HTTP requests sent again after a failed one, within one ask."""
    truncated: int = 0

    def totals(self) -> dict[str, float]:
        """Tokens by kind and the cost, under the names that results use."""
        return {**vars(self.usage), "cost_usd": self.cost_usd}

    @property
    def latencies_s(self) -> list[float]:
        """Of each attempt that got an answer."""
        return [a.latency_s for a in self.attempts if a.outcome == "ok"]


@dataclass(frozen=True)
class Exchange:
    """One prompt and its answer, for whoever records them."""

    backend: str
    system_sha256: str
    prompt: str
    answer: Answer
    latency_s: float
    attempts: int
    max_tokens: int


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
        self._system_sha256 = system_sha256(backend)

    def plan(self, ctx: PlanningContext) -> PlanDraft:
        """A valid plan for the context, or PlanningError naming what was wrong with each try."""
        deadline = Deadline(self.config.deadline_s)
        budget = self.backend.answer_budget(ctx.grid)
        problems: list[Problem] = []
        repair = self.config.repair
        tries = self.config.max_repairs + 1 if repair else 1
        for _ in range(tries):
            asked = dataclasses.replace(ctx, feedback=_feedback(problems)) if problems else ctx
            self.stats.reprompts += bool(problems)
            answer, budget = self._complete_answer(user_message(asked), asked, deadline, budget)
            checked = read_answer(
                answer.content,
                ctx.grid,
                ctx.occupied,
                strict=self.config.strict,
                repair=repair,
                blocked=ctx.blocked,
            )
            self.stats.repairs.update(checked.repairs)
            self.stats.failures.update(p.kind for p in checked.problems)
            if checked.ok and checked.draft is not None:
                if not checked.draft.recoverable:
                    raise PlanningError(
                        f"the planner says the design cannot be recovered: {checked.draft.reasoning}"
                    )
                return checked.draft
            problems = checked.problems
        after = f"after {tries} tries" if repair else "with repair off"
        raise PlanningError(
            f"no valid plan {after}; the last answer had " + "; ".join(str(p) for p in problems)
        )

    def _complete_answer(
        self, prompt: str, ctx: PlanningContext, deadline: Deadline, budget: int
    ) -> tuple[Answer, int]:
        """An answer that was not cut off, and the token limit it was given. A cut-off answer is
        asked again once with a doubled limit; cut off again, the plan fails."""
        answer = self._ask(prompt, ctx, deadline, budget)
        if answer.stop == "truncated":
            raised = min(budget * 2, self.backend.max_answer_tokens)
            if raised > budget:
                budget = raised
                answer = self._ask(prompt, ctx, deadline, budget)
        if answer.stop == "truncated":
            raise TruncatedAnswer(
                f"the model's answer was cut off at its limit of {budget} tokens "
                f"({answer.stop_reason}), so it was not used. Set a larger max_tokens in the planner "
                "config, or ask for a smaller design"
            )
        if answer.stop == "overflow":
            raise LlmRejected(
                "the prompt and the answer do not fit in the model's context window; "
                "ask for a smaller pad or use a model with a larger window"
            )
        if answer.stop == "refused":
            raise RefusedAnswer(
                f"the model declined to plan this request ({answer.stop_reason or 'refusal'})"
            )
        return answer, budget

    def _ask(self, prompt: str, ctx: PlanningContext, deadline: Deadline, budget: int) -> Answer:
        call = Call(deadline, budget)
        try:
            answer = self.backend.ask(prompt, ctx, call)
        finally:
            self.stats.attempts.extend(call.attempts)
            self.stats.retries += max(len(call.attempts) - 1, 0)
            self.stats.waited_s += call.waited_s
        self._count(answer)
        if self._on_exchange:
            latency = call.attempts[-1].latency_s if call.attempts else 0.0
            self._on_exchange(
                Exchange(
                    self.backend.name,
                    self._system_sha256,
                    prompt,
                    answer,
                    latency,
                    max(len(call.attempts), 1),
                    budget,
                )
            )
        return answer

    def _count(self, answer: Answer) -> None:
        self.stats.calls += 1
        self.stats.truncated += answer.stop == "truncated"
        self.stats.usage.add(answer.usage)
        if self.backend.name in ("offline", "replay"):
            return
        price = price_for(answer.model, self.config.prices)
        if price is None:
            self.stats.unpriced.add(answer.model)
        else:
            self.stats.cost_usd += answer.usage.cost_usd(price)


def _feedback(problems: list[Problem]) -> str:
    lines = [f"- {p}" for p in problems]
    return "\n".join([*lines, "Answer again with a corrected plan that follows the rules and the schema."])
