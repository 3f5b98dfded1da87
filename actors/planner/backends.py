"""Planning backends behind one small interface: given the prompt and its context, answer.

Every backend's answer goes through the same validation (validate.py), the offline planner's too.
The network backends (anthropic_backend.py, openai_backend.py) retry through llm.py, under the
plan's deadline, and say how each answer ended: complete, cut off at its token limit, or refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

from llmdrone.actors.planner import offline
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.errors import PlanningError
from llmdrone.actors.planner.llm import Call
from llmdrone.actors.planner.pricing import Usage
from llmdrone.actors.planner.prompt import PlanningContext, system_prompt
from llmdrone.schemas.keys import PLANNER_LLM
from llmdrone.schemas.messages import LlmExchange

BACKENDS = ("offline", "anthropic", "openai", "replay")
Stop = Literal["end", "truncated", "refused", "overflow"]
"""How an answer ended: complete, cut off at its token limit, refused, or with the model's
context window full."""


@dataclass(frozen=True)
class Answer:
    content: str | dict[str, Any]
    """The model's text, or the arguments of its tool call."""
    model: str
    """The model id the service answered with, often dated (gpt-4o-2024-08-06)."""
    usage: Usage = field(default_factory=Usage)
    stop: Stop = "end"
    stop_reason: str = ""
    """The provider's own word for how the answer ended (end_turn, max_tokens, length, ...)."""

    def text(self) -> str:
        return self.content if isinstance(self.content, str) else json.dumps(self.content)


class PlannerBackend(Protocol):
    name: str
    system: str
    """The fixed system prompt, with this backend's output instructions."""

    def answer_budget(self, grid: int) -> int:
        """The token limit of an answer for a grid x grid pad; 0 where there is none."""
        ...

    max_answer_tokens: int
    """The most the token limit may be raised to after a cut-off answer."""

    def ask(self, prompt: str, ctx: PlanningContext, call: Call) -> Answer: ...


class OfflineBackend:
    """The embedded planner: reads the request itself and ignores the prompt text. It refuses a
    request it read only in part, unless best_effort (offline.plan_answer)."""

    name = "offline"
    system = system_prompt("json")
    max_answer_tokens = 0

    def __init__(self, best_effort: bool = False) -> None:
        self.best_effort = best_effort

    def answer_budget(self, grid: int) -> int:
        return 0

    def ask(self, prompt: str, ctx: PlanningContext, call: Call) -> Answer:
        try:
            plan = offline.plan_answer(
                ctx.request,
                ctx.grid,
                ctx.occupied,
                ctx.misplaced is not None or bool(ctx.blocked),
                ctx.previous_target,
                ctx.blocked,
                self.best_effort,
            )
        except offline.NotUnderstood as exc:
            raise PlanningError(str(exc)) from exc
        return Answer(plan, model="offline")


class ReplayBackend:
    """Answers each prompt with the answer a recorded build got for the same prompt."""

    name = "replay"
    system = system_prompt("json")
    max_answer_tokens = 0

    def __init__(self, config: PlannerConfig) -> None:
        from llmdrone.recorder.mcapfile import RecordingError, read_messages  # only replay needs mcap

        if not config.replay.file:
            raise PlanningError("the replay planner needs a recording: set [replay] file in the config")
        path = Path(config.replay.file)
        try:
            exchanges = [
                msg for _, msg, _ in read_messages(path, PLANNER_LLM) if isinstance(msg, LlmExchange)
            ]
        except (OSError, RecordingError) as exc:
            raise PlanningError(f"the replay planner cannot read {path}: {exc}") from exc
        if not exchanges:
            raise PlanningError(f"{path} holds no LLM exchanges to replay")
        self._answers: dict[str, list[LlmExchange]] = {}
        for exchange in exchanges:
            self._answers.setdefault(exchange.prompt, []).append(exchange)

    def answer_budget(self, grid: int) -> int:
        return 0

    def ask(self, prompt: str, ctx: PlanningContext, call: Call) -> Answer:
        recorded = self._answers.get(prompt)
        if not recorded:
            raise PlanningError("the recording holds no answer to this prompt; the build has diverged")
        exchange = recorded.pop(0) if len(recorded) > 1 else recorded[0]
        usage = Usage(
            exchange.input_tokens,
            exchange.output_tokens,
            exchange.cache_read_tokens,
            exchange.cache_write_tokens,
        )
        stops: dict[str, Stop] = {"truncated": "truncated", "refused": "refused", "overflow": "overflow"}
        return Answer(exchange.answer, exchange.model, usage, stops.get(exchange.stop, "end"))


def make_backend(name: str, config: PlannerConfig | None = None) -> PlannerBackend:
    config = config or PlannerConfig()
    if name == "offline":
        return OfflineBackend(config.best_effort)
    if name == "anthropic":
        from llmdrone.actors.planner.anthropic_backend import AnthropicBackend

        return AnthropicBackend(config)
    if name == "openai":
        from llmdrone.actors.planner.openai_backend import OpenAIBackend

        return OpenAIBackend(config)
    if name == "replay":
        return ReplayBackend(config)
    raise PlanningError(f"unknown planner {name!r}; choose one of {', '.join(BACKENDS)}")
