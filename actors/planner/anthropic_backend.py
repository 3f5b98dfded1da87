"""Claude through the Messages API.

Two answer formats, chosen per model:
- "tool": a forced call of the submit_plan tool. Forced tool use cannot be combined with thinking,
  and models from Sonnet 5 on think unless told not to, so thinking is turned off explicitly.
- "structured": the plan as JSON text under output_config.format. For models that always think
  (Fable 5, Mythos 5), which answer a forced tool call or thinking "disabled" with HTTP 400.

The fixed system prompt carries a cache breakpoint: the tools and system prompt together are long
enough to be cached by every current model (see examples.py), and the usage's cache counts are read.
"""

from __future__ import annotations

import json
import os
from typing import Any

from llmdrone.actors.planner.backends import Answer, Stop
from llmdrone.actors.planner.config import AnthropicSettings, PlannerConfig
from llmdrone.actors.planner.errors import PlanningError
from llmdrone.actors.planner.llm import (
    CONNECT_TIMEOUT_S,
    Call,
    Provider,
    attempt_timeout,
    call_with_retries,
)
from llmdrone.actors.planner.pricing import Usage
from llmdrone.actors.planner.prompt import TOOL_NAME, PlanningContext, plan_schema, system_prompt

KEY_ENV = "ANTHROPIC_API_KEY"
ALWAYS_THINKING = ("claude-fable-5", "claude-mythos-5")
# Models that take output_config.effort, from Anthropic's migration guide; others answer 400.
TAKES_EFFORT = ("claude-fable-5", "claude-mythos-5", "claude-sonnet-5", "claude-sonnet-4-6", "claude-opus-4-")
NO_EFFORT = ("claude-opus-4-0", "claude-opus-4-1")
# The largest max_tokens each model accepts, from Anthropic's model overview; 128K otherwise.
MAX_OUTPUT = {
    "claude-haiku-4-5": 64_000,
    "claude-sonnet-4-5": 64_000,
    "claude-opus-4-5": 64_000,
    "claude-opus-4-1": 32_000,
}
STOPS: dict[str, Stop] = {
    "max_tokens": "truncated",
    "model_context_window_exceeded": "overflow",
    "refusal": "refused",
}


def answer_format(settings: AnthropicSettings) -> str:
    if settings.answer != "auto":
        return settings.answer
    return "structured" if settings.model.startswith(ALWAYS_THINKING) else "tool"


def takes_effort(model: str) -> bool:
    return model.startswith(TAKES_EFFORT) and not model.startswith(NO_EFFORT)


def max_output(model: str) -> int:
    return next((limit for family, limit in MAX_OUTPUT.items() if model.startswith(family)), 128_000)


class AnthropicBackend:
    name = "anthropic"

    def __init__(self, config: PlannerConfig) -> None:
        key = os.environ.get(KEY_ENV, "")
        if not key:
            raise PlanningError(f"the anthropic planner needs {KEY_ENV} in the environment")
        import anthropic  # loaded only when this backend is used, which takes seconds

        self.settings = config.anthropic
        self.format = answer_format(self.settings)
        self.system = system_prompt(
            "tool" if self.format == "tool" else "json", config.prompt, config.plan_format
        )
        self.schema = plan_schema(config.plan_format)
        self.max_answer_tokens = max_output(self.settings.model)
        self._provider = Provider(
            name="the Anthropic API",
            status_error=anthropic.APIStatusError,
            timeout_error=anthropic.APITimeoutError,
            connection_error=anthropic.APIConnectionError,
            key_env=KEY_ENV,
            secrets=(key,),
        )
        self._client = anthropic.Anthropic(
            api_key=key, base_url=self.settings.base_url or None, max_retries=0
        )
        self._timeout = anthropic.Timeout

    def answer_budget(self, grid: int) -> int:
        """Room for every cell of the pad, ~12 tokens each, and the rest of the plan."""
        wanted = self.settings.max_tokens or 1024 + 12 * grid * grid
        return min(wanted + (4096 if self.format == "structured" else 0), self.max_answer_tokens)

    def ask(self, prompt: str, ctx: PlanningContext, call: Call) -> Answer:
        request: dict[str, Any] = {
            "model": self.settings.model,
            "max_tokens": call.max_tokens,
            "system": [{"type": "text", "text": self.system, "cache_control": {"type": "ephemeral"}}],
            "messages": [{"role": "user", "content": prompt}],
        }
        if self.format == "tool":
            request["tools"] = [
                {"name": TOOL_NAME, "description": "Submit the build plan.", "input_schema": self.schema}
            ]
            request["tool_choice"] = {"type": "tool", "name": TOOL_NAME}
            request["thinking"] = {"type": "disabled"}
        else:
            request["output_config"] = {"format": {"type": "json_schema", "schema": self.schema}}
            if takes_effort(self.settings.model):
                request["output_config"]["effort"] = "low"  # a plan needs little thought
        response = call_with_retries(
            lambda timeout: self._client.messages.create(
                **request, timeout=self._timeout(timeout, connect=min(CONNECT_TIMEOUT_S, timeout))
            ),
            call,
            self._provider,
            max_retries=self.settings.max_retries,
            timeout_s=attempt_timeout(self.settings.timeout_s, call.max_tokens),
        )
        tool_inputs = [b.input for b in response.content if b.type == "tool_use" and b.name == TOOL_NAME]
        texts = [b.text for b in response.content if b.type == "text"]
        content: str | dict[str, Any] = (
            tool_inputs[0]
            if len(tool_inputs) == 1
            else "\n".join([*texts, *(json.dumps(i) for i in tool_inputs)])
        )
        usage = response.usage
        return Answer(
            content,
            response.model,
            Usage(
                input_tokens=usage.input_tokens,
                output_tokens=usage.output_tokens,
                cache_read_tokens=usage.cache_read_input_tokens or 0,
                cache_write_tokens=usage.cache_creation_input_tokens or 0,
            ),
            stop=STOPS.get(response.stop_reason or "", "end"),
            stop_reason=response.stop_reason or "",
        )
