"""The real anthropic and openai SDKs against strict local stand-ins of their services
(tests/llm_server.py). Each defect found against the real services has a test here."""

import json
import logging
import time

import anthropic
import msgspec
import pytest

from llmdrone.actors.planner.anthropic_backend import AnthropicBackend
from llmdrone.actors.planner.backends import ReplayBackend
from llmdrone.actors.planner.config import AnthropicSettings, OpenAISettings, PlannerConfig, ReplaySettings
from llmdrone.actors.planner.errors import (
    LlmAuthFailed,
    LlmDeadline,
    LlmRejected,
    LlmUnavailable,
    PlanningError,
    RefusedAnswer,
    TruncatedAnswer,
)
from llmdrone.actors.planner.openai_backend import OpenAIBackend, normalise_base_url, token_param
from llmdrone.actors.planner.planning import Planner, system_sha256
from llmdrone.actors.planner.pricing import DEFAULT_PRICES, Usage, price_for
from llmdrone.actors.planner.prompt import PlanDraft, PlanningContext, user_message
from llmdrone.recorder.mcapfile import McapRecorder
from llmdrone.schemas import keys
from llmdrone.schemas.messages import LlmExchange
from tests.conftest import llmdrone
from tests.llm_server import TEST_KEY, Fail, LlmServer, approx_tokens, plan, refusal, text

pytestmark = pytest.mark.integration

GOOD = {
    "title": "bar",
    "new_cells": [[0, 0], [1, 0]],
    "existing_cells_used": [],
    "reasoning": "a bar",
    "recoverable": True,
}
CTX = PlanningContext("a 2 by 1 bar in the bottom left", 4)


def full_pad(grid: int) -> dict:
    cells = [[x, y] for y in range(grid) for x in range(grid)]
    return {**GOOD, "title": "filled pad", "new_cells": cells}


@pytest.fixture(autouse=True)
def api_key(monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", TEST_KEY)
    monkeypatch.setenv("OPENAI_API_KEY", TEST_KEY)


def anthropic_planner(
    server: LlmServer, exchanges=None, deadline_s=60.0, max_repairs=2, **settings
) -> Planner:
    settings = {"max_retries": 2, **settings}
    config = PlannerConfig(
        anthropic=AnthropicSettings(base_url=server.url, **settings),
        deadline_s=deadline_s,
        max_repairs=max_repairs,
    )
    on_exchange = exchanges.append if exchanges is not None else None
    return Planner(AnthropicBackend(config), config, on_exchange=on_exchange)


def openai_planner(server: LlmServer, base="/v1", api_key_env="OPENAI_API_KEY", **settings) -> Planner:
    settings = {"max_retries": 2, **settings}
    config = PlannerConfig(
        openai=OpenAISettings(base_url=server.url + base, api_key_env=api_key_env, **settings)
    )
    return Planner(OpenAIBackend(config), config)


def user_text(request) -> str:
    return request.body["messages"][-1]["content"]


# --- Anthropic: the request the real API accepts ---------------------------------------------------


def test_a_forced_tool_call_with_an_inline_object_schema_and_thinking_off(tmp_path):
    exchanges = []
    with LlmServer([plan(GOOD)]) as server:
        planner = anthropic_planner(server, exchanges)
        draft = planner.plan(CTX)
    assert draft.new_cells == [(0, 0), (1, 0)]
    (request,) = server.requests
    assert request.path == "/v1/messages" and request.status == 200
    body = request.body
    assert body["model"] == "claude-sonnet-5"
    (tool,) = body["tools"]
    assert tool["input_schema"]["type"] == "object" and "$ref" not in tool["input_schema"]
    assert body["tool_choice"] == {"type": "tool", "name": "submit_plan"}
    assert body["thinking"] == {"type": "disabled"}, "forced tool use cannot run with thinking"
    assert body["system"][-1]["cache_control"] == {"type": "ephemeral"}
    assert "<design_request>\na 2 by 1 bar in the bottom left\n</design_request>" in user_text(request)
    (exchange,) = exchanges
    assert TEST_KEY not in exchange.prompt and TEST_KEY not in exchange.answer.text()


def test_the_stand_in_refuses_what_the_old_backend_sent():
    """The schema as msgspec writes it ($ref, no type at the root), forced tool use while Sonnet 5
    thinks, and the retired default model: each is refused as the real API refuses it."""
    client = anthropic.Anthropic(api_key=TEST_KEY, max_retries=0)
    old_schema = msgspec.json.schema(PlanDraft)
    assert "type" not in old_schema
    base = {"max_tokens": 100, "messages": [{"role": "user", "content": "plan"}]}
    forced = {"tool_choice": {"type": "tool", "name": "submit_plan"}}
    tool = {"name": "submit_plan", "input_schema": {"type": "object", "properties": {}}}
    with LlmServer([]) as server:
        client = client.with_options(base_url=server.url)
        cases = [
            {
                "model": "claude-sonnet-5",
                "tools": [{"name": "submit_plan", "input_schema": old_schema}],
                **forced,
            },
            {"model": "claude-sonnet-5", "tools": [tool], **forced, "thinking": {"type": "adaptive"}},
            {"model": "claude-fable-5", "tools": [tool], **forced},
            {"model": "claude-sonnet-5", "max_tokens": 200_000},
        ]
        for case in cases:
            with pytest.raises(anthropic.BadRequestError):
                client.messages.create(**{**base, **case}, timeout=10)
        with pytest.raises(anthropic.NotFoundError, match="claude-sonnet-4-5"):
            client.messages.create(model="claude-sonnet-4-5", **base)
    assert [r.status for r in server.requests] == [400, 400, 400, 400, 404]


def test_a_retired_model_is_a_clear_error_tried_once():
    with LlmServer([plan(GOOD)]) as server:
        planner = anthropic_planner(server, model="claude-sonnet-4-5")
        with pytest.raises(LlmRejected, match=r"404 not_found_error.*check the model id") as caught:
            planner.plan(CTX)
    assert "retries" not in str(caught.value) and len(server.requests) == 1
    assert [a.outcome for a in planner.stats.attempts] == ["http 404 not_found_error"]


def test_a_model_that_always_thinks_answers_through_structured_output():
    with LlmServer([plan(GOOD)]) as server:
        planner = anthropic_planner(server, model="claude-fable-5")
        assert planner.plan(CTX).new_cells == [(0, 0), (1, 0)]
    body = server.requests[0].body
    assert "tools" not in body and "tool_choice" not in body and "thinking" not in body
    assert body["output_config"]["format"]["schema"]["type"] == "object"
    assert "submit_plan" not in body["system"][0]["text"]


def test_the_fixed_prompt_is_cached_and_the_cache_is_counted():
    exchanges = []
    with LlmServer([plan(GOOD), plan(GOOD)]) as server:
        planner = anthropic_planner(server, exchanges)
        planner.plan(CTX)
        planner.plan(PlanningContext("a heart", 9, occupied=((1, 1),)))
    first, second = (r.body for r in server.requests)
    assert first["system"] == second["system"] and first["tools"] == second["tools"]
    assert server.cache.writes == 1 and server.cache.reads == 1
    prefix = json.dumps([*first["tools"], *first["system"]])
    assert approx_tokens(prefix) >= 4096, "Sonnet 5 caches nothing shorter"
    written, read = exchanges[0].answer.usage, exchanges[1].answer.usage
    assert written.cache_write_tokens > 4096 and read.cache_read_tokens == written.cache_write_tokens
    usage = planner.stats.usage
    assert usage.cache_read_tokens > 0 and usage.cache_write_tokens > 0
    price = DEFAULT_PRICES["claude-sonnet-5"]
    expected = Usage(**vars(written)).cost_usd(price) + Usage(**vars(read)).cost_usd(price)
    assert planner.stats.cost_usd == pytest.approx(expected) and planner.stats.cost_usd > 0


def test_dated_model_ids_are_priced():
    with LlmServer([plan(GOOD)]) as server:
        planner = anthropic_planner(server, model="claude-haiku-4-5")
        planner.plan(CTX)
    assert planner.stats.unpriced == set()
    expected = planner.stats.usage.cost_usd(DEFAULT_PRICES["claude-haiku-4-5"])
    assert planner.stats.cost_usd == pytest.approx(expected) and expected > 0
    assert price_for("claude-haiku-4-5-20251001", DEFAULT_PRICES) == DEFAULT_PRICES["claude-haiku-4-5"]
    assert price_for("gpt-4o-2024-08-06", DEFAULT_PRICES) == DEFAULT_PRICES["gpt-4o"]
    assert price_for("gpt-4o-mini-2024-07-18", DEFAULT_PRICES) == DEFAULT_PRICES["gpt-4o-mini"]
    assert price_for("claude-opus-4-1-20250805", DEFAULT_PRICES) == DEFAULT_PRICES["claude-opus-4-1"]
    assert price_for("gpt-5-mini-2025-08-07", DEFAULT_PRICES) == DEFAULT_PRICES["gpt-5-mini"]
    for cousin in ("claude-sonnet-5-5", "gpt-5-pro", "mystery-model"):
        assert price_for(cousin, DEFAULT_PRICES) is None, "never priced as a cousin"


# --- Anthropic: truncation -------------------------------------------------------------------------


def test_the_answer_budget_scales_with_the_pad():
    with LlmServer([plan(full_pad(50))]) as server:
        planner = anthropic_planner(server)
        draft = planner.plan(PlanningContext("fill the whole pad", 50))
    assert len(draft.new_cells) == 2500
    assert server.requests[0].body["max_tokens"] == 1024 + 12 * 2500


def test_a_cut_off_answer_that_still_parses_is_never_used():
    exchanges = []
    with LlmServer([plan(full_pad(50)), plan(full_pad(50))]) as server:
        planner = anthropic_planner(server, exchanges, max_tokens=2048)
        with pytest.raises(TruncatedAnswer, match="cut off at its limit of 4096 tokens"):
            planner.plan(PlanningContext("fill the whole pad", 50))
    assert [r.body["max_tokens"] for r in server.requests] == [2048, 4096], "raised once, then failed"
    cut = exchanges[0].answer
    assert cut.stop == "truncated" and cut.stop_reason == "max_tokens"
    assert isinstance(cut.content, dict) and 0 < len(cut.content["new_cells"]) < 2500, "it parses"
    assert planner.stats.truncated == 2 and planner.stats.failures == {}


def test_a_cut_off_answer_is_asked_again_with_a_larger_budget():
    with LlmServer([plan(full_pad(20)), plan(full_pad(20))]) as server:
        planner = anthropic_planner(server, max_tokens=2000)
        draft = planner.plan(PlanningContext("fill the whole pad", 20))
    assert len(draft.new_cells) == 400
    assert [r.body["max_tokens"] for r in server.requests] == [2000, 4000]


def test_effort_goes_only_to_models_that_take_it():
    with LlmServer([plan(GOOD), plan(GOOD)]) as server:
        anthropic_planner(server, model="claude-fable-5").plan(CTX)
        anthropic_planner(server, model="claude-haiku-4-5", answer="structured").plan(CTX)
    fable, haiku = (r.body["output_config"] for r in server.requests)
    assert fable["effort"] == "low" and "effort" not in haiku
    assert [r.status for r in server.requests] == [200, 200]


def test_a_long_answer_gets_a_longer_timeout():
    from llmdrone.actors.planner.llm import attempt_timeout

    assert attempt_timeout(60, 2000) == 60
    assert attempt_timeout(60, 1024 + 12 * 2500) == pytest.approx(31024 / 40)


def test_a_refusal_is_its_own_error():
    with LlmServer([refusal()]) as server, pytest.raises(RefusedAnswer, match="declined"):
        anthropic_planner(server, model="claude-fable-5").plan(CTX)


# --- Anthropic: time ------------------------------------------------------------------------------


def test_a_long_retry_after_is_capped_by_the_deadline():
    with LlmServer([Fail(429, "rate_limit_error", retry_after_s=3600), plan(GOOD)]) as server:
        planner = anthropic_planner(server, deadline_s=5)
        start = time.monotonic()
        with pytest.raises(LlmDeadline, match=r"asked to wait 3600 s.*deadline of 5 s"):
            planner.plan(CTX)
    assert time.monotonic() - start < 2 and len(server.requests) == 1


@pytest.mark.parametrize(
    ("status", "kind"), [(429, "rate_limit_error"), (529, "overloaded_error"), (500, "api_error")]
)
def test_rate_limits_overload_and_server_errors_are_retried_and_counted(status, kind):
    with LlmServer([Fail(status, kind, retry_after_s=0), plan(GOOD)]) as server:
        planner = anthropic_planner(server)
        assert planner.plan(CTX).new_cells == [(0, 0), (1, 0)]
    assert len(server.requests) == 2
    outcomes = [a.outcome for a in planner.stats.attempts]
    assert outcomes == [f"http {status} {kind}", "ok"]
    assert planner.stats.calls == 1 and len(planner.stats.latencies_s) == 1


def test_latency_is_of_each_attempt_without_the_back_off():
    with LlmServer([Fail(529, "overloaded_error", delay_s=0.2), plan(GOOD, delay_s=0.3)]) as server:
        planner = anthropic_planner(server)
        planner.plan(CTX)
    failed, answered = planner.stats.attempts
    assert 0.2 <= failed.latency_s < 0.5 and 0.3 <= answered.latency_s < 0.6
    assert planner.stats.waited_s > 0.3, "the back-off is counted apart"
    assert planner.stats.latencies_s == [answered.latency_s]


def test_a_timeout_fails_in_bounded_time():
    with LlmServer([plan(GOOD, delay_s=3.0)] * 3) as server:
        planner = anthropic_planner(server, timeout_s=0.3, max_retries=1, max_tokens=10)
        start = time.monotonic()
        with pytest.raises(
            LlmUnavailable, match=r"failed 2 times in a row; the last: no answer within 0\.3 s"
        ):
            planner.plan(CTX)
    assert time.monotonic() - start < 3
    assert [a.outcome for a in planner.stats.attempts] == ["timeout", "timeout"]


def test_one_deadline_covers_every_reprompt():
    bad = {**GOOD, "new_cells": [[0, 9]]}
    with LlmServer([plan(bad, delay_s=0.4)] * 5) as server:
        planner = anthropic_planner(server, deadline_s=1.0, timeout_s=30, max_repairs=4)
        start = time.monotonic()
        with pytest.raises(LlmDeadline):
            planner.plan(CTX)
    assert time.monotonic() - start < 1.6
    assert len(server.requests) <= 3


def test_the_service_saying_do_not_retry_is_obeyed():
    script = [Fail(529, "overloaded_error", should_retry=False), plan(GOOD)]
    with LlmServer(script) as server, pytest.raises(LlmUnavailable, match="rejected the request"):
        anthropic_planner(server).plan(CTX)
    assert len(server.requests) == 1


# --- Anthropic: errors and keys --------------------------------------------------------------------


def test_a_wrong_key_is_an_auth_error_that_names_no_part_of_it(monkeypatch, caplog):
    monkeypatch.setenv("ANTHROPIC_API_KEY", "the-wrong-key-0123456789")
    caplog.set_level(logging.DEBUG)
    with LlmServer([plan(GOOD)]) as server:
        planner = anthropic_planner(server)
        with pytest.raises(
            LlmAuthFailed, match=r"refused the key \(HTTP 401 authentication_error\)"
        ) as caught:
            planner.plan(CTX)
    message = str(caught.value)
    assert "retries" not in message and "0123456789" not in message and "wrong-key" not in message
    assert "0123456789" not in caplog.text
    assert len(server.requests) == 1


def test_no_api_key_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("ANTHROPIC_API_KEY")
    with pytest.raises(PlanningError, match="needs ANTHROPIC_API_KEY"):
        AnthropicBackend(PlannerConfig())


# --- Anthropic: answers that need a reprompt -------------------------------------------------------


def test_a_tool_input_that_breaks_the_schema_is_reprompted():
    with LlmServer([plan({"title": "bar", "cells": [[0, 0]]}), plan(GOOD)]) as server:
        planner = anthropic_planner(server)
        draft = planner.plan(CTX)
    assert draft.new_cells == [(0, 0), (1, 0)]
    retry = user_text(server.requests[1])
    assert "# Problems with your last answer" in retry and "schema_mismatch" in retry
    assert planner.stats.failures == {"schema_mismatch": 1} and planner.stats.calls == 2


def test_out_of_bounds_cells_are_reprompted():
    bad = {**GOOD, "new_cells": [[0, 0], [4, 0]]}
    with LlmServer([plan(bad), plan(GOOD)]) as server:
        anthropic_planner(server).plan(CTX)
    assert "out_of_bounds: cells [(4, 0)] are off the 4x4 grid" in user_text(server.requests[1])


def test_answers_that_stay_invalid_fail_the_plan_clearly():
    bad = {**GOOD, "new_cells": [[0.5, 1]]}
    with LlmServer([plan(bad)] * 3) as server:
        planner = anthropic_planner(server)
        with pytest.raises(PlanningError, match=r"no valid plan after 3 tries.*non_integer"):
            planner.plan(CTX)
    assert planner.stats.failures == {"non_integer": 3}


def test_an_unrecoverable_replan_fails_with_the_models_reason():
    answer = {**GOOD, "new_cells": [], "recoverable": False, "reasoning": "the block sits where the eye goes"}
    with LlmServer([plan(answer)]) as server, pytest.raises(PlanningError, match="eye goes"):
        anthropic_planner(server).plan(CTX)


# --- OpenAI-compatible servers ---------------------------------------------------------------------


def test_openai_strict_structured_outputs():
    with LlmServer([plan(GOOD), plan(GOOD)], profile="openai") as server:
        planner = openai_planner(server, model="gpt-4o")
        planner.plan(CTX)
        planner.plan(CTX)
    first, second = server.requests
    assert first.path == "/v1/chat/completions" and first.status == second.status == 200
    assert first.headers["authorization"] == f"Bearer {TEST_KEY}"
    fmt = first.body["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    system = first.body["messages"][0]["content"]
    assert "submit_plan" not in system and "JSON schema" in system
    assert planner.stats.usage.cache_read_tokens > 0, "the second request read the cached prefix"
    assert planner.stats.unpriced == set() and planner.stats.cost_usd > 0


def test_a_server_without_structured_outputs_gets_json_mode(caplog):
    with LlmServer([plan(GOOD), plan(GOOD)], profile="llamacpp", api_key=None, json_schema=False) as server:
        planner = openai_planner(server, model="local", api_key_env="")
        planner.plan(CTX)
        planner.plan(CTX)
    formats = [(r.status, r.body["response_format"]["type"]) for r in server.requests]
    assert formats == [(400, "json_schema"), (200, "json_object"), (200, "json_object")]
    assert "JSON mode" in caplog.text


def test_json_mode_answers_that_are_not_a_plan_are_reprompted():
    with LlmServer([text('{"answer": 42}'), plan(GOOD)], profile="ollama") as server:
        planner = openai_planner(server, model="llama3.1:8b", output="json_object")
        assert planner.plan(CTX).new_cells == [(0, 0), (1, 0)]
    assert planner.stats.failures == {"schema_mismatch": 1}


def test_no_key_for_a_remote_endpoint_is_an_error_before_any_request(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY")
    with pytest.raises(PlanningError, match=r"needs \$OPENAI_API_KEY to use https://api.openai.com/v1"):
        OpenAIBackend(PlannerConfig())


def test_the_openai_key_never_goes_to_another_host_by_default():
    gemini = OpenAISettings(base_url="https://generativelanguage.googleapis.com/v1beta/openai/")
    with pytest.raises(PlanningError, match=r"sends no key to https://generativelanguage.*set api_key_env"):
        OpenAIBackend(PlannerConfig(openai=gemini))


def test_a_local_server_needs_no_key_and_gets_none():
    """OPENAI_API_KEY is set, and still not sent to a server on this machine."""
    with LlmServer([plan(GOOD)], profile="ollama", api_key=None) as server:
        planner = openai_planner(server, model="llama3.1:8b", api_key_env="auto")
        planner.plan(CTX)
    assert "authorization" not in server.requests[0].headers


def test_a_password_in_the_base_url_stays_out_of_messages():
    script = [Fail(500, "server_error", should_retry=False)]
    with LlmServer(script, profile="vllm", api_key=None) as server:
        url = server.url.replace("http://", "http://user:hunter2@")
        settings = OpenAISettings(base_url=url, api_key_env="", model="Qwen/Qwen2.5-7B-Instruct")
        config = PlannerConfig(openai=settings)
        with pytest.raises(LlmUnavailable) as caught:
            Planner(OpenAIBackend(config), config).plan(CTX)
    assert "hunter2" not in str(caught.value) and server.url in str(caught.value)


def test_a_wrong_gemini_key_is_an_auth_error():
    """Gemini answers a bad key with HTTP 400 INVALID_ARGUMENT, reason API_KEY_INVALID."""
    with LlmServer([plan(GOOD)], profile="gemini", api_key="AIza-the-right-one") as server:
        planner = openai_planner(server, base="/v1beta/openai/", model="gemini-2.5-flash")
        with pytest.raises(LlmAuthFailed, match=r"refused the key \(HTTP 400 INVALID_ARGUMENT\)"):
            planner.plan(CTX)
    assert len(server.requests) == 1


def test_a_wrong_key_never_shows_its_masked_tail(caplog):
    caplog.set_level(logging.DEBUG)
    with LlmServer([plan(GOOD)], profile="openai", api_key="sk-the-right-one-9999") as server:
        planner = openai_planner(server, model="gpt-4o")
        with pytest.raises(LlmAuthFailed) as caught:
            planner.plan(CTX)
    tail = TEST_KEY[-4:]
    assert tail == "leak" and tail not in str(caught.value) and "****" not in str(caught.value)
    assert tail not in caplog.text
    assert len(server.requests) == 1


@pytest.mark.parametrize(
    ("given", "expected"),
    [
        ("http://127.0.0.1:11434", "http://127.0.0.1:11434/v1"),
        ("http://127.0.0.1:8000/", "http://127.0.0.1:8000/v1"),
        ("http://localhost:8080/v1/chat/completions", "http://localhost:8080/v1"),
        (
            "https://generativelanguage.googleapis.com/v1beta/openai/",
            "https://generativelanguage.googleapis.com/v1beta/openai",
        ),
    ],
)
def test_base_urls_are_normalised(given, expected):
    assert normalise_base_url(given) == expected


def test_a_base_url_without_v1_reaches_the_right_path():
    with LlmServer([plan(GOOD)], profile="vllm", api_key=None) as server:
        openai_planner(server, base="", model="Qwen/Qwen2.5-7B-Instruct").plan(CTX)
    assert server.requests[0].path == "/v1/chat/completions" and server.requests[0].status == 200


def test_the_token_limit_parameter_fits_the_server():
    assert token_param("auto", "https://api.openai.com/v1") == "max_completion_tokens"
    assert token_param("auto", "http://127.0.0.1:11434/v1") == "max_tokens"
    with LlmServer([plan(GOOD), plan(GOOD)], profile="openai") as server:
        with pytest.raises(LlmRejected, match="max_completion_tokens"):
            openai_planner(server, model="o3", token_param="max_tokens").plan(CTX)
        openai_planner(server, model="o3", token_param="max_completion_tokens").plan(CTX)
    assert [r.status for r in server.requests] == [400, 200]
    assert server.requests[1].body["max_completion_tokens"] == 1024 + 12 * 16 + 4096


def test_a_cut_off_openai_answer_is_never_used():
    with LlmServer([plan(full_pad(50)), plan(full_pad(50))], profile="vllm", api_key=None) as server:
        planner = openai_planner(server, model="Qwen/Qwen2.5-7B-Instruct", max_tokens=3000)
        with pytest.raises(TruncatedAnswer, match="length"):
            planner.plan(PlanningContext("fill the whole pad", 50))
    assert [r.body["max_tokens"] for r in server.requests] == [3000, 6000]


@pytest.mark.parametrize(
    ("profile", "base", "model", "key"),
    [
        ("gemini", "/v1beta/openai/", "gemini-2.5-flash", TEST_KEY),
        ("ollama", "/v1", "llama3.1:8b", None),
        ("llamacpp", "/v1", "any-loaded-model", None),
        ("vllm", "/v1", "Qwen/Qwen2.5-7B-Instruct", TEST_KEY),
    ],
)
def test_each_compatible_server_plans(profile, base, model, key):
    with LlmServer([plan(GOOD)], profile=profile, api_key=key) as server:
        planner = openai_planner(server, base=base, model=model)
        assert planner.plan(CTX).new_cells == [(0, 0), (1, 0)]
    assert server.requests[0].status == 200


def test_an_unknown_local_model_is_named():
    server = LlmServer([plan(GOOD)], profile="ollama", api_key=None)
    with server, pytest.raises(LlmRejected, match=r"llama9.*not found"):
        openai_planner(server, model="llama9").plan(CTX)


# --- Replay ---------------------------------------------------------------------------------------


def test_replay_answers_recorded_prompts_and_refuses_new_ones(tmp_path):
    path = tmp_path / "build.mcap"
    recorder = McapRecorder(path)
    config = PlannerConfig(replay=ReplaySettings(file=str(path)))
    exchange = LlmExchange(
        build_id="b",
        stamp_ns=1,
        backend="anthropic",
        model="claude-sonnet-5",
        system_sha256="0" * 64,
        prompt=user_message(CTX),
        answer=msgspec.json.encode(GOOD).decode(),
        cache_read_tokens=5000,
    )
    recorder.write(keys.PLANNER_LLM.key("lab"), exchange, 1)
    recorder.close()
    backend = ReplayBackend(config)
    planner = Planner(backend, config)
    assert planner.plan(CTX).new_cells == [(0, 0), (1, 0)]
    assert planner.stats.usage.cache_read_tokens == 5000 and planner.stats.cost_usd == 0
    assert len(system_sha256(backend)) == 64
    with pytest.raises(PlanningError, match="diverged"):
        planner.plan(PlanningContext("something else", 4))
    with pytest.raises(PlanningError, match="needs a recording"):
        ReplayBackend(PlannerConfig())


# --- llmdrone planner check -----------------------------------------------------------------------


def run_check(server: LlmServer, *args: str):
    env = {"ANTHROPIC_API_KEY": TEST_KEY, "ANTHROPIC_BASE_URL": server.url}
    return llmdrone("planner", "check", *args, env=env)


def test_planner_check_reports_model_caching_latency_and_cost():
    dot = {**GOOD, "new_cells": [[1, 1]]}
    with LlmServer([plan(dot), plan(dot)]) as server:
        result = run_check(server)
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert "model claude-sonnet-5" in out and "answered by claude-sonnet-5; the plan is as expected" in out
    assert "prompt caching works" in out and "2 requests" in out and "cost $0.0" in out
    assert TEST_KEY not in out


def test_planner_check_fails_clearly():
    with LlmServer([Fail(401, "authentication_error")]) as server:
        result = run_check(server)
    assert result.returncode == 1 and "refused the key" in result.stdout
