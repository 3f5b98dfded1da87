"""Planning backends behind one small interface: given the prompt and its context, answer.

Every backend's answer goes through the same validation (validate.py), the offline planner's too.
Network faults (timeouts, 429 and 529 answers, dropped connections) are retried by the SDKs with
exponential backoff, a bounded number of times, each attempt under a timeout: a build never hangs.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from llmdrone.actors.planner import offline
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.layout import build_order
from llmdrone.actors.planner.prompt import OUTPUT_SCHEMA, PlanningContext
from llmdrone.schemas.keys import PLANNER_LLM
from llmdrone.schemas.messages import LlmExchange

BACKENDS = ("offline", "anthropic", "openai", "replay")
TOOL_NAME = "submit_plan"


class PlanningError(RuntimeError):
    """No plan could be had; the text says why, for the user."""


@dataclass(frozen=True)
class Answer:
    content: str | dict[str, Any]
    """The model's text, or the arguments of its tool call."""
    model: str
    input_tokens: int = 0
    output_tokens: int = 0

    def text(self) -> str:
        return self.content if isinstance(self.content, str) else json.dumps(self.content)


class PlannerBackend(Protocol):
    name: str

    def ask(self, system: str, prompt: str, ctx: PlanningContext) -> Answer: ...


class OfflineBackend:
    """The embedded planner: reads the request itself and ignores the prompt text."""

    name = "offline"

    def ask(self, system: str, prompt: str, ctx: PlanningContext) -> Answer:
        try:
            design = offline.design_for(ctx.request, ctx.grid, ctx.occupied)
        except offline.NotUnderstood as exc:
            raise PlanningError(str(exc)) from exc
        placed = set(ctx.occupied)
        if ctx.misplaced is None:
            reasoning, target = f"drew {design.title} from the offline vocabulary", design.cells
        else:
            reasoning, target = offline.replan(design, placed, ctx.grid, set(ctx.previous_target))
        plan = {
            "title": design.title,
            "new_cells": [list(c) for c in build_order(target - placed)],
            "existing_cells_used": [list(c) for c in build_order(target & placed)],
            "reasoning": reasoning,
        }
        return Answer(plan, model="offline")


class AnthropicBackend:
    """Claude through the Messages API, answering through a forced tool call."""

    name = "anthropic"

    def __init__(self, config: PlannerConfig) -> None:
        import anthropic  # loaded only when this backend is used

        if not os.environ.get("ANTHROPIC_API_KEY"):
            raise PlanningError("the anthropic planner needs ANTHROPIC_API_KEY in the environment")
        settings = config.anthropic
        self.settings = settings
        self._errors = anthropic.APIError
        self._client = anthropic.Anthropic(
            base_url=settings.base_url or None, max_retries=settings.max_retries, timeout=settings.timeout_s
        )

    def ask(self, system: str, prompt: str, ctx: PlanningContext) -> Answer:
        try:
            response = self._client.messages.create(
                model=self.settings.model,
                max_tokens=self.settings.max_tokens,
                system=[{"type": "text", "text": system, "cache_control": {"type": "ephemeral"}}],
                tools=[
                    {
                        "name": TOOL_NAME,
                        "description": "Submit the build plan.",
                        "input_schema": OUTPUT_SCHEMA,
                    }
                ],
                tool_choice={"type": "tool", "name": TOOL_NAME},
                messages=[{"role": "user", "content": prompt}],
            )
        except self._errors as exc:
            raise PlanningError(f"the Anthropic API failed after retries: {exc}") from exc
        tool_inputs = [b.input for b in response.content if b.type == "tool_use"]
        texts = [b.text for b in response.content if b.type == "text"]
        content: str | dict[str, Any] = (
            tool_inputs[0]
            if len(tool_inputs) == 1
            else "\n".join([*texts, *(json.dumps(i) for i in tool_inputs)])
        )
        usage = response.usage
        return Answer(content, response.model, usage.input_tokens, usage.output_tokens)


class OpenAIBackend:
    """Any OpenAI-compatible chat completions endpoint: OpenAI, Gemini's, vLLM, llama.cpp, Ollama."""

    name = "openai"

    def __init__(self, config: PlannerConfig) -> None:
        import openai  # loaded only when this backend is used

        settings = config.openai
        self.settings = settings
        self._errors = openai.APIError
        self._client = openai.OpenAI(
            base_url=settings.base_url,
            api_key=os.environ.get(settings.api_key_env) or "not-needed",
            max_retries=settings.max_retries,
            timeout=settings.timeout_s,
        )

    def ask(self, system: str, prompt: str, ctx: PlanningContext) -> Answer:
        extra: dict[str, Any] = (
            {"response_format": {"type": "json_object"}} if self.settings.json_mode else {}
        )
        try:
            response = self._client.chat.completions.create(
                model=self.settings.model,
                max_tokens=self.settings.max_tokens,
                messages=[{"role": "system", "content": system}, {"role": "user", "content": prompt}],
                **extra,
            )
        except self._errors as exc:
            raise PlanningError(
                f"the OpenAI-compatible API at {self.settings.base_url} failed: {exc}"
            ) from exc
        if not response.choices:
            raise PlanningError("the OpenAI-compatible API answered with no choices")
        usage = response.usage
        return Answer(
            response.choices[0].message.content or "",
            response.model or self.settings.model,
            usage.prompt_tokens if usage else 0,
            usage.completion_tokens if usage else 0,
        )


class ReplayBackend:
    """Answers each prompt with the answer a recorded build got for the same prompt."""

    name = "replay"

    def __init__(self, config: PlannerConfig) -> None:
        from llmdrone.recorder.mcapfile import (
            RecordingError,
            read_messages,
        )  # the planner needs no mcap otherwise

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

    def ask(self, system: str, prompt: str, ctx: PlanningContext) -> Answer:
        recorded = self._answers.get(prompt)
        if not recorded:
            raise PlanningError("the recording holds no answer to this prompt; the build has diverged")
        exchange = recorded.pop(0) if len(recorded) > 1 else recorded[0]
        return Answer(exchange.answer, exchange.model, exchange.input_tokens, exchange.output_tokens)


def make_backend(name: str, config: PlannerConfig | None = None) -> PlannerBackend:
    config = config or PlannerConfig()
    if name == "offline":
        return OfflineBackend()
    if name == "anthropic":
        return AnthropicBackend(config)
    if name == "openai":
        return OpenAIBackend(config)
    if name == "replay":
        return ReplayBackend(config)
    raise PlanningError(f"unknown planner {name!r}; choose one of {', '.join(BACKENDS)}")
