"""The program answer format: a model answers with a design program (program.py) instead of a list
of cells, through the real anthropic and openai SDKs against the strict local stand-ins
(tests/llm_server.py). The planner compiles the program; a compile error goes back as a repair."""

from typing import get_args

import jsonschema
import msgspec
import pytest

from llmdrone.actors.planner.anthropic_backend import AnthropicBackend
from llmdrone.actors.planner.config import (
    AnthropicSettings,
    OpenAISettings,
    PlannerConfig,
    PromptVariant,
)
from llmdrone.actors.planner.openai_backend import OpenAIBackend
from llmdrone.actors.planner.planning import Planner
from llmdrone.actors.planner.program import Step, answer_schema, decode_answer
from llmdrone.actors.planner.prompt import PROGRAM_SCHEMA, PlanningContext, system_prompt
from tests.llm_server import TEST_KEY, LlmServer, plan

CTX = PlanningContext("a 3 by 3 hollow square in the top right", 6, occupied=((5, 5),))
SQUARE = {(x, y) for x in (3, 4, 5) for y in (3, 4, 5)} - {(4, 4)}


def answer(*steps: dict, title: str = "square") -> dict:
    """A program as strict structured outputs send it: every field of every step, null if unused."""
    fields = answer_schema()["properties"]["steps"]["items"]["properties"]
    full = [{name: step.get(name) for name in fields} for step in steps]
    return {"title": title, "steps": full, "reasoning": "a hollow square", "recoverable": True}


GOOD = answer({"shape": "square", "width": 3, "hollow": True, "region": "top right"})
TOO_BIG = answer({"shape": "square", "width": 7})


@pytest.fixture(autouse=True)
def api_key(monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", TEST_KEY)
    monkeypatch.setenv("OPENAI_API_KEY", TEST_KEY)


def planner_for(kind: str, server: LlmServer, variant: PromptVariant = "default") -> Planner:
    if kind == "anthropic":
        config = PlannerConfig(
            anthropic=AnthropicSettings(base_url=server.url, max_retries=1),
            plan_format="program",
            prompt=variant,
        )
        return Planner(AnthropicBackend(config), config)
    config = PlannerConfig(
        openai=OpenAISettings(base_url=server.url + "/v1", api_key_env="OPENAI_API_KEY", max_retries=1),
        plan_format="program",
        prompt=variant,
    )
    return Planner(OpenAIBackend(config), config)


def sent_schema(kind: str, body: dict) -> dict:
    if kind == "anthropic":
        return body["tools"][0]["input_schema"]
    return body["response_format"]["json_schema"]["schema"]


def sent_system(kind: str, body: dict) -> str:
    return body["system"][0]["text"] if kind == "anthropic" else body["messages"][0]["content"]


def test_the_schema_is_one_both_services_take_and_covers_every_step_field():
    jsonschema.Draft202012Validator.check_schema(PROGRAM_SCHEMA)
    step = PROGRAM_SCHEMA["properties"]["steps"]["items"]
    assert set(step["properties"]) == set(Step.__struct_fields__) == set(step["required"])
    assert step["additionalProperties"] is False and PROGRAM_SCHEMA["additionalProperties"] is False
    jsonschema.validate(GOOD, PROGRAM_SCHEMA)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(answer({"shape": "blob"}), PROGRAM_SCHEMA)
    assert decode_answer(GOOD).steps == [Step(shape="square", width=3, hollow=True, region="top right")]


@pytest.mark.integration
@pytest.mark.parametrize("variant", get_args(PromptVariant))
@pytest.mark.parametrize("kind", ["anthropic", "openai"])
def test_a_program_answer_is_compiled_into_the_plan(kind, variant):
    with LlmServer([plan(GOOD)]) as server:
        draft = planner_for(kind, server, variant).plan(CTX)
    (request,) = server.requests
    assert request.status == 200
    assert sent_schema(kind, request.body) == PROGRAM_SCHEMA
    output = "tool" if kind == "anthropic" else "json"
    system = sent_system(kind, request.body)
    assert system == system_prompt(output, variant, "program")
    assert "# The design program" in system and system != system_prompt(output, variant, "cells")
    assert set(draft.new_cells) == SQUARE - {(5, 5)} and draft.existing_cells_used == [(5, 5)]
    assert draft.new_cells == sorted(draft.new_cells, key=lambda c: (c[1], c[0])), "bottom row first"


@pytest.mark.integration
@pytest.mark.parametrize("kind", ["anthropic", "openai"])
def test_a_program_that_cannot_be_drawn_is_repaired_with_the_compile_error(kind):
    with LlmServer([plan(TOO_BIG), plan(GOOD)]) as server:
        planner = planner_for(kind, server)
        draft = planner.plan(CTX)
    assert set(draft.new_cells) == SQUARE - {(5, 5)}
    retry = server.requests[1].body["messages"][-1]["content"]
    assert "# Problems with your last answer" in retry
    assert "program_error: step 1 (square): a 7 by 7 square does not fit on a 6x6 grid" in retry
    assert planner.stats.failures == {"program_error": 1} and planner.stats.calls == 2


def test_every_worked_example_is_a_program_that_draws_its_plan():
    from llmdrone.actors.planner.examples import EXAMPLES, answer_for, program_for
    from llmdrone.actors.planner.validate import read_answer

    for ctx in EXAMPLES:
        cells = answer_for(ctx)
        program = program_for(ctx, cells)
        checked = read_answer(msgspec.json.decode(msgspec.json.encode(program)), ctx.grid, ctx.occupied)
        assert checked.ok, (ctx.request, checked.problems)
        assert checked.draft is not None
        drawn = set(checked.draft.new_cells) | set(checked.draft.existing_cells_used)
        wanted = {tuple(c) for c in [*cells["new_cells"], *cells["existing_cells_used"]]}
        assert drawn == wanted, ctx.request


def test_a_program_draws_nothing_on_a_blocked_cell():
    from llmdrone.actors.planner.validate import read_answer

    checked = read_answer(GOOD, CTX.grid, CTX.occupied, blocked=[(4, 3)])
    assert checked.ok and set(checked.draft.new_cells) == SQUARE - {(4, 3), (5, 5)}
    assert checked.repairs == ["dropped_blocked"]
