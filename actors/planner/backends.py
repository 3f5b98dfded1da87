"""Planning backends behind one small interface: given a PlanningContext, return a PlanDraft."""

from __future__ import annotations

import os
from typing import Protocol

import msgspec

from llmdrone.actors.planner import offline
from llmdrone.actors.planner.layout import build_order
from llmdrone.actors.planner.prompt import (
    OUTPUT_SCHEMA,
    SYSTEM,
    PlanDraft,
    PlanningContext,
    user_message,
)

DEFAULT_ANTHROPIC_MODEL = "claude-sonnet-4-5"


class PlanningError(RuntimeError):
    """The backend could not produce a plan; the text says why, for the user."""


class PlannerBackend(Protocol):
    name: str

    def plan(self, ctx: PlanningContext) -> PlanDraft: ...


class OfflineBackend:
    name = "offline"

    def plan(self, ctx: PlanningContext) -> PlanDraft:
        try:
            design = offline.design_for(ctx.request, ctx.grid)
        except offline.NotUnderstood as exc:
            raise PlanningError(str(exc)) from exc
        placed = set(ctx.occupied)
        if ctx.misplaced is None:
            reasoning, target = f"drew a {design.title} from the offline vocabulary", design.cells
        else:
            reasoning, target = offline.replan(design, placed, ctx.grid, set(ctx.previous_target))
        return PlanDraft(
            title=design.title,
            new_cells=build_order(target - placed),
            existing_cells_used=build_order(target & placed),
            reasoning=reasoning,
        )


class AnthropicBackend:
    """Claude through the Messages API, answering through a forced tool call."""

    name = "anthropic"

    def __init__(self, model: str = DEFAULT_ANTHROPIC_MODEL, base_url: str | None = None) -> None:
        import anthropic

        if not os.environ.get("ANTHROPIC_API_KEY"):
            raise PlanningError("the anthropic planner needs ANTHROPIC_API_KEY in the environment")
        self.model = model
        self._client = anthropic.Anthropic(base_url=base_url, max_retries=3, timeout=60.0)

    def plan(self, ctx: PlanningContext) -> PlanDraft:
        import anthropic

        try:
            response = self._client.messages.create(
                model=self.model,
                max_tokens=4096,
                system=[{"type": "text", "text": SYSTEM, "cache_control": {"type": "ephemeral"}}],
                tools=[
                    {
                        "name": "submit_plan",
                        "description": "Submit the build plan.",
                        "input_schema": OUTPUT_SCHEMA,
                    }
                ],
                tool_choice={"type": "tool", "name": "submit_plan"},
                messages=[{"role": "user", "content": user_message(ctx)}],
            )
        except anthropic.APIError as exc:
            raise PlanningError(f"the Anthropic API failed: {exc}") from exc
        for block in response.content:
            if block.type == "tool_use":
                try:
                    return msgspec.convert(block.input, PlanDraft)
                except msgspec.ValidationError as exc:
                    raise PlanningError(f"the model's plan does not match the schema: {exc}") from exc
        raise PlanningError("the model answered without a plan")


BACKENDS = ("offline", "anthropic")


def make_backend(name: str) -> PlannerBackend:
    if name == "offline":
        return OfflineBackend()
    if name == "anthropic":
        return AnthropicBackend(
            model=os.environ.get("LLMDRONE_ANTHROPIC_MODEL", DEFAULT_ANTHROPIC_MODEL),
            base_url=os.environ.get("ANTHROPIC_BASE_URL"),
        )
    raise PlanningError(f"unknown planner {name!r}; choose one of {', '.join(BACKENDS)}")
