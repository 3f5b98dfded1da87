"""The real anthropic and openai SDKs against a local server that speaks their APIs."""

import time

import msgspec
import pytest

from llmdrone.actors.planner.backends import AnthropicBackend, OpenAIBackend, PlanningError, ReplayBackend
from llmdrone.actors.planner.config import AnthropicSettings, OpenAISettings, PlannerConfig, ReplaySettings
from llmdrone.actors.planner.planning import SYSTEM_SHA256, Planner
from llmdrone.actors.planner.prompt import SYSTEM, PlanningContext
from llmdrone.recorder.mcapfile import McapRecorder
from llmdrone.schemas import keys
from llmdrone.schemas.messages import LlmExchange
from tests.llm_server import (
    LlmServer,
    anthropic_error,
    anthropic_text,
    anthropic_tool,
    openai_error,
    openai_text,
)

KEY = "test-key-that-must-never-leak"
GOOD = {"title": "bar", "new_cells": [[0, 0], [1, 0]], "existing_cells_used": [], "reasoning": "a bar"}
CTX = PlanningContext("a 2 by 1 bar in the bottom left", 4)


@pytest.fixture(autouse=True)
def api_key(monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", KEY)
    monkeypatch.setenv("OPENAI_API_KEY", "sk-openai-test")


def anthropic_planner(server: LlmServer, exchanges=None, **settings) -> Planner:
    config = PlannerConfig(anthropic=AnthropicSettings(base_url=server.url, **{"max_retries": 2, **settings}))
    return Planner(
        AnthropicBackend(config), config, on_exchange=exchanges.append if exchanges is not None else None
    )


def openai_planner(server: LlmServer, **settings) -> Planner:
    config = PlannerConfig(
        openai=OpenAISettings(base_url=server.url + "/v1", **{"max_retries": 2, **settings})
    )
    return Planner(OpenAIBackend(config), config)


def user_text(request) -> str:
    return request["body"]["messages"][-1]["content"]


def test_a_good_tool_answer_becomes_a_plan(tmp_path):
    exchanges = []
    with LlmServer([anthropic_tool(GOOD)]) as server:
        planner = anthropic_planner(server, exchanges)
        draft = planner.plan(CTX)
    assert draft.new_cells == [(0, 0), (1, 0)]
    (request,) = server.requests
    assert request["path"] == "/v1/messages"
    body = request["body"]
    assert body["system"][0]["text"] == SYSTEM and body["system"][0]["cache_control"] == {"type": "ephemeral"}
    assert body["tool_choice"] == {"type": "tool", "name": "submit_plan"}
    assert "<design_request>\na 2 by 1 bar in the bottom left\n</design_request>" in user_text(request)
    assert planner.stats.input_tokens == 120 and planner.stats.output_tokens == 40
    (exchange,) = exchanges
    assert KEY not in exchange.prompt and KEY not in exchange.answer.text()


def test_the_fixed_prompt_is_byte_identical_between_calls():
    with LlmServer([anthropic_tool(GOOD), anthropic_tool(GOOD)]) as server:
        planner = anthropic_planner(server)
        planner.plan(CTX)
        planner.plan(PlanningContext("a heart", 9, occupied=((1, 1),)))
    first, second = (r["body"] for r in server.requests)
    assert first["system"] == second["system"] and first["tools"] == second["tools"]
    assert user_text(server.requests[0]) != user_text(server.requests[1])


def test_malformed_json_is_reprompted_with_the_error():
    with LlmServer([anthropic_text("{this is not json"), anthropic_tool(GOOD)]) as server:
        planner = anthropic_planner(server)
        draft = planner.plan(CTX)
    assert draft.new_cells == [(0, 0), (1, 0)]
    retry = user_text(server.requests[1])
    assert "# Problems with your last answer" in retry and "unparseable" in retry
    assert planner.stats.failures == {"unparseable": 1} and planner.stats.calls == 2


def test_out_of_bounds_cells_are_reprompted():
    bad = {**GOOD, "new_cells": [[0, 0], [4, 0]]}
    with LlmServer([anthropic_tool(bad), anthropic_tool(GOOD)]) as server:
        planner = anthropic_planner(server)
        planner.plan(CTX)
    assert "out_of_bounds: cells [(4, 0)] are off the 4x4 grid" in user_text(server.requests[1])


def test_a_split_design_is_merged():
    first = {**GOOD, "new_cells": [[0, 0]]}
    second = {**GOOD, "new_cells": [[1, 0], [2, 0]]}
    import json

    text = f"Part one:\n```json\n{json.dumps(first)}\n```\nPart two:\n```json\n{json.dumps(second)}\n```"
    with LlmServer([anthropic_text(text)]) as server:
        planner = anthropic_planner(server)
        draft = planner.plan(CTX)
    assert draft.new_cells == [(0, 0), (1, 0), (2, 0)]
    assert planner.stats.repairs == {"merged_split": 1}


@pytest.mark.parametrize(("status", "kind"), [(429, "rate_limit_error"), (529, "overloaded_error")])
def test_rate_limits_and_overload_are_retried(status, kind):
    with LlmServer([anthropic_error(status, kind), anthropic_tool(GOOD)]) as server:
        draft = anthropic_planner(server).plan(CTX)
    assert draft.new_cells == [(0, 0), (1, 0)] and len(server.requests) == 2


def test_a_timeout_fails_in_bounded_time():
    with LlmServer([anthropic_tool(GOOD)] * 3) as server:
        for scripted in server.script:
            scripted.delay_s = 3.0
        planner = anthropic_planner(server, timeout_s=0.3, max_retries=1)
        start = time.monotonic()
        with pytest.raises(PlanningError, match="failed after retries"):
            planner.plan(CTX)
    assert time.monotonic() - start < 5
    assert len(server.requests) == 2, "one try and one retry"


def test_answers_that_stay_invalid_fail_the_plan_clearly():
    bad = {**GOOD, "new_cells": [[0.5, 1]]}
    with LlmServer([anthropic_tool(bad)] * 3) as server:
        planner = anthropic_planner(server)
        with pytest.raises(PlanningError, match=r"no valid plan after 3 tries.*non_integer"):
            planner.plan(CTX)
    assert planner.stats.failures == {"non_integer": 3}


def test_no_api_key_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("ANTHROPIC_API_KEY")
    with pytest.raises(PlanningError, match="needs ANTHROPIC_API_KEY"):
        AnthropicBackend(PlannerConfig())


def test_an_unrecoverable_replan_fails_with_the_models_reason():
    answer = {**GOOD, "new_cells": [], "recoverable": False, "reasoning": "the block sits where the eye goes"}
    with LlmServer([anthropic_tool(answer)]) as server, pytest.raises(PlanningError, match="eye goes"):
        anthropic_planner(server).plan(CTX)


def test_openai_compatible_endpoint():
    import json

    with LlmServer(
        [openai_error(429), openai_text("not json at all"), openai_text(json.dumps(GOOD))]
    ) as server:
        planner = openai_planner(server, model="llama3")
        draft = planner.plan(CTX)
    assert draft.new_cells == [(0, 0), (1, 0)]
    assert [r["path"] for r in server.requests] == ["/v1/chat/completions"] * 3
    body = server.requests[-1]["body"]
    assert body["model"] == "llama3" and body["response_format"] == {"type": "json_object"}
    assert body["messages"][0] == {"role": "system", "content": SYSTEM}
    assert server.requests[-1]["headers"]["authorization"] == "Bearer sk-openai-test"
    assert planner.stats.failures == {"unparseable": 1}


def test_replay_answers_recorded_prompts_and_refuses_new_ones(tmp_path):
    from llmdrone.actors.planner.prompt import user_message

    path = tmp_path / "build.mcap"
    recorder = McapRecorder(path)
    exchange = LlmExchange(
        build_id="b",
        stamp_ns=1,
        backend="anthropic",
        model="claude-sonnet-4-5",
        system_sha256=SYSTEM_SHA256,
        prompt=user_message(CTX),
        answer=msgspec.json.encode(GOOD).decode(),
    )
    recorder.write(keys.PLANNER_LLM.key("lab"), exchange, 1)
    recorder.close()
    config = PlannerConfig(replay=ReplaySettings(file=str(path)))
    planner = Planner(ReplayBackend(config), config)
    assert planner.plan(CTX).new_cells == [(0, 0), (1, 0)]
    with pytest.raises(PlanningError, match="diverged"):
        planner.plan(PlanningContext("something else", 4))
    with pytest.raises(PlanningError, match="needs a recording"):
        ReplayBackend(PlannerConfig())
