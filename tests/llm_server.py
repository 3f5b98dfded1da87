"""Local stand-ins for the Anthropic Messages API and for OpenAI-compatible chat completions
servers, as strict as the services they stand for.

Each request is validated the way the documented API validates it, before any scripted answer is
spent: a request the real service would refuse gets the real status, error body and headers. A
valid request is answered by the next scripted model behaviour (a plan, some text, a refusal or a
failure), shaped the way the request asked for it: a forced tool call, structured output or text,
with dated model ids, usage with the cache fields, and a stop reason that follows from max_tokens.
Tokens are estimated as words and punctuation marks, which undercounts real tokenizers a little.

Sources, read on the providers' documentation:
- Messages API, request and response: https://docs.anthropic.com/en/api/messages
- errors, request-id, retry-after and x-should-retry: https://docs.anthropic.com/en/api/errors and
  https://docs.anthropic.com/en/api/rate-limits
- tool use and tool_choice: https://docs.anthropic.com/en/docs/agents-and-tools/tool-use/implement-tool-use
- thinking with forced tool use (auto and none only): https://docs.anthropic.com/en/docs/build-with-claude/extended-thinking
- structured outputs (output_config.format): https://docs.anthropic.com/en/docs/build-with-claude/structured-outputs
- prompt caching, breakpoints and minimum lengths: https://docs.anthropic.com/en/docs/build-with-claude/prompt-caching
- models, limits and retirements: https://docs.anthropic.com/en/docs/about-claude/models/overview and
  https://docs.anthropic.com/en/docs/about-claude/model-deprecations; Sonnet 5 and Fable 5 behaviour
  from the migration guide, https://docs.anthropic.com/en/docs/about-claude/models/migrating-to-claude-5
- chat completions: https://platform.openai.com/docs/api-reference/chat/create
- structured outputs and their strict schema rules: https://platform.openai.com/docs/guides/structured-outputs
- JSON mode's "json" rule: https://platform.openai.com/docs/guides/structured-outputs#json-mode
- reasoning models and max_completion_tokens: https://platform.openai.com/docs/guides/reasoning
- error codes: https://platform.openai.com/docs/guides/error-codes
- automatic prompt caching (1024 tokens, 128-token steps): https://platform.openai.com/docs/guides/prompt-caching
- Ollama: https://github.com/ollama/ollama/blob/main/docs/openai.md
- llama.cpp's server: https://github.com/ggml-org/llama.cpp/blob/master/tools/server/README.md
- vLLM: https://docs.vllm.ai/en/latest/serving/openai_compatible_server.html
- Gemini's OpenAI endpoint: https://ai.google.dev/gemini-api/docs/openai
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import secrets
import threading
import time
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import jsonschema

TEST_KEY = "test-key-that-must-never-leak"
TOOL_NAME_RE = re.compile(r"^[a-zA-Z0-9_-]{1,64}$")


def approx_tokens(text: str) -> int:
    return len(re.findall(r"\w+|[^\w\s]", text))


# --- what the scripted model does ------------------------------------------------------------------


@dataclass
class Reply:
    """The model's answer: a plan (as a tool call, structured output or JSON text, as asked), or
    raw text where the request allows text."""

    plan: dict[str, Any] | None = None
    text: str | None = None
    refuse: bool = False
    delay_s: float = 0.0


@dataclass
class Fail:
    """The service fails the request with this status and error type."""

    status: int
    type: str
    message: str = ""
    retry_after_s: int | None = None
    should_retry: bool | None = None
    delay_s: float = 0.0


def plan(answer: dict[str, Any], delay_s: float = 0.0) -> Reply:
    return Reply(plan=answer, delay_s=delay_s)


def text(answer: str) -> Reply:
    return Reply(text=answer)


def refusal() -> Reply:
    return Reply(refuse=True)


class ScriptError(AssertionError):
    """A test scripted an answer that the real service could not give to this request."""


@dataclass
class Rejected(Exception):
    status: int
    type: str
    message: str
    code: str | None = None


# --- Anthropic -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClaudeModel:
    served_as: str
    max_output: int
    min_cache: int
    thinking: str
    """What an omitted thinking field means: "off", "adaptive" or "always" (cannot be disabled)."""
    manual_thinking: bool
    """Accepts thinking {type: enabled, budget_tokens}."""
    sampling: bool
    """Accepts non-default temperature, top_p and top_k."""
    prefill: bool
    effort: bool
    """Accepts output_config.effort."""


_HAIKU = ClaudeModel("claude-haiku-4-5-20251001", 64_000, 4096, "off", True, True, True, False)
_FABLE = ClaudeModel("claude-fable-5", 128_000, 2048, "always", False, False, False, True)
CLAUDE_MODELS = {
    # Sonnet 5's minimum cacheable prefix is not in the caching table; assumed as for Opus 4.7,
    # whose tokenizer it shares.
    "claude-sonnet-5": ClaudeModel("claude-sonnet-5", 128_000, 4096, "adaptive", False, False, False, True),
    "claude-sonnet-4-6": ClaudeModel("claude-sonnet-4-6", 128_000, 2048, "off", True, True, False, True),
    "claude-opus-4-8": ClaudeModel("claude-opus-4-8", 128_000, 4096, "off", False, False, False, True),
    "claude-opus-4-7": ClaudeModel("claude-opus-4-7", 128_000, 4096, "off", False, False, False, True),
    "claude-opus-4-6": ClaudeModel("claude-opus-4-6", 128_000, 4096, "off", True, True, False, True),
    "claude-opus-4-5": ClaudeModel("claude-opus-4-5-20251101", 64_000, 4096, "off", True, True, True, True),
    "claude-haiku-4-5": _HAIKU,
    "claude-haiku-4-5-20251001": _HAIKU,
    "claude-fable-5": _FABLE,
    "claude-mythos-5": dataclasses.replace(_FABLE, served_as="claude-mythos-5"),
}
"""Served today. Retired models, claude-sonnet-4-5 (end of November 2026) among them, answer 404."""

ANTHROPIC_FIELDS = {
    "model", "max_tokens", "messages", "system", "tools", "tool_choice", "thinking", "metadata",
    "stop_sequences", "stream", "temperature", "top_p", "top_k", "output_config", "service_tier",
}  # fmt: skip


def _anthropic_validate(body: Any) -> ClaudeModel:
    if not isinstance(body, dict):
        raise Rejected(400, "invalid_request_error", "the request body must be a JSON object")
    for name in body:
        if name not in ANTHROPIC_FIELDS:
            raise Rejected(400, "invalid_request_error", f"{name}: Extra inputs are not permitted")
    for name in ("model", "max_tokens", "messages"):
        if name not in body:
            raise Rejected(400, "invalid_request_error", f"{name}: Field required")
    if not isinstance(body["model"], str):
        raise Rejected(400, "invalid_request_error", "model: Input should be a valid string")
    max_tokens = body["max_tokens"]
    if not isinstance(max_tokens, int) or isinstance(max_tokens, bool) or max_tokens < 1:
        raise Rejected(400, "invalid_request_error", "max_tokens: Input should be an integer of at least 1")
    if body.get("stream"):
        raise ScriptError("the stand-in does not stream; the planner never asks to")
    _anthropic_messages(body["messages"])
    _anthropic_system(body.get("system"))
    tools = body.get("tools", [])
    names = _anthropic_tools(tools)
    choice = body.get("tool_choice")
    forced = _anthropic_tool_choice(choice, names)
    config = body.get("output_config")
    _output_config(config)
    if _cache_breakpoints(body) > 4:
        raise Rejected(
            400, "invalid_request_error", "A maximum of 4 blocks with cache_control may be provided."
        )
    model = CLAUDE_MODELS.get(body["model"])
    if model is None:
        raise Rejected(404, "not_found_error", f"model: {body['model']}")
    if max_tokens > model.max_output:
        raise Rejected(
            400,
            "invalid_request_error",
            f"max_tokens: {max_tokens} > {model.max_output}, which is the maximum allowed number of "
            f"output tokens for {body['model']}",
        )
    if config and config.get("effort") is not None and not model.effort:
        raise Rejected(
            400, "invalid_request_error", f"output_config.effort: is not supported for {body['model']}"
        )
    thinking = _thinking(body.get("thinking"), model, max_tokens)
    if forced and thinking in ("enabled", "adaptive"):
        raise Rejected(
            400,
            "invalid_request_error",
            "Thinking may not be enabled when tool_choice forces tool use.",
        )
    if not model.sampling:
        for name, default in (("temperature", 1.0), ("top_p", None), ("top_k", None)):
            if name in body and body[name] != default:
                raise Rejected(400, "invalid_request_error", f"{name}: is not supported for {body['model']}")
    if body["messages"][-1]["role"] == "assistant" and not model.prefill:
        raise Rejected(
            400,
            "invalid_request_error",
            "This model does not support assistant message prefill. The conversation must end with a "
            "user message.",
        )
    return model


def _anthropic_messages(messages: Any) -> None:
    if not isinstance(messages, list) or not messages:
        raise Rejected(400, "invalid_request_error", "messages: at least one message is required")
    previous = None
    for i, message in enumerate(messages):
        if not isinstance(message, dict) or message.get("role") not in ("user", "assistant"):
            raise Rejected(
                400, "invalid_request_error", f"messages.{i}.role: Input should be 'user' or 'assistant'"
            )
        if i == 0 and message["role"] != "user":
            raise Rejected(400, "invalid_request_error", 'messages: first message must use the "user" role')
        if message["role"] == previous:
            raise Rejected(
                400, "invalid_request_error", 'messages: roles must alternate between "user" and "assistant"'
            )
        previous = message["role"]
        content = message.get("content")
        if isinstance(content, str):
            if not content:
                raise Rejected(
                    400, "invalid_request_error", f"messages.{i}: text content blocks must be non-empty"
                )
        elif not isinstance(content, list) or not all(isinstance(b, dict) and "type" in b for b in content):
            raise Rejected(
                400, "invalid_request_error", f"messages.{i}.content: Input should be a valid list"
            )


def _anthropic_system(system: Any) -> None:
    if system is None or isinstance(system, str):
        return
    if not isinstance(system, list):
        raise Rejected(400, "invalid_request_error", "system: Input should be a valid string or list")
    for i, block in enumerate(system):
        if (
            not isinstance(block, dict)
            or block.get("type") != "text"
            or not isinstance(block.get("text"), str)
        ):
            raise Rejected(400, "invalid_request_error", f"system.{i}: Input should be a text block")
        _cache_control(block.get("cache_control"), f"system.{i}")


def _anthropic_tools(tools: Any) -> list[str]:
    if not isinstance(tools, list):
        raise Rejected(400, "invalid_request_error", "tools: Input should be a valid list")
    names = []
    for i, tool in enumerate(tools):
        if not isinstance(tool, dict) or not TOOL_NAME_RE.match(str(tool.get("name", ""))):
            raise Rejected(
                400,
                "invalid_request_error",
                f"tools.{i}.custom.name: String should match pattern '^[a-zA-Z0-9_-]{{1,64}}$'",
            )
        schema = tool.get("input_schema")
        if not isinstance(schema, dict):
            raise Rejected(400, "invalid_request_error", f"tools.{i}.custom.input_schema: Field required")
        if schema.get("type") != "object":
            raise Rejected(
                400, "invalid_request_error", f"tools.{i}.custom.input_schema.type: Field required"
            )
        _json_schema(schema, f"tools.{i}.custom.input_schema")
        _cache_control(tool.get("cache_control"), f"tools.{i}")
        if tool["name"] in names:
            raise Rejected(400, "invalid_request_error", f"tools: Tool names must be unique: {tool['name']}")
        names.append(tool["name"])
    return names


def _anthropic_tool_choice(choice: Any, names: list[str]) -> bool:
    """Whether the choice forces a tool call."""
    if choice is None:
        return False
    kind = choice.get("type") if isinstance(choice, dict) else None
    if kind not in ("auto", "any", "tool", "none"):
        raise Rejected(
            400, "invalid_request_error", "tool_choice.type: Input should be 'auto', 'any', 'tool' or 'none'"
        )
    if kind in ("any", "tool") and not names:
        raise Rejected(
            400, "invalid_request_error", "tool_choice: may only be specified while providing tools"
        )
    if kind == "tool" and choice.get("name") not in names:
        raise Rejected(
            400, "invalid_request_error", f"tool_choice.name: tool {choice.get('name')!r} not found in tools"
        )
    return kind in ("any", "tool")


def _thinking(thinking: Any, model: ClaudeModel, max_tokens: int) -> str:
    """What thinking the request runs with: "off", "enabled", "adaptive"."""
    if thinking is None:
        return "adaptive" if model.thinking in ("adaptive", "always") else "off"
    kind = thinking.get("type") if isinstance(thinking, dict) else None
    if kind == "disabled":
        if model.thinking == "always":
            raise Rejected(
                400, "invalid_request_error", "thinking.type: 'disabled' is not supported for this model"
            )
        return "off"
    if kind == "adaptive":
        return "adaptive"
    if kind == "enabled":
        if not model.manual_thinking:
            raise Rejected(
                400,
                "invalid_request_error",
                "thinking.type.enabled is not supported for this model. Use thinking.type.adaptive",
            )
        budget = thinking.get("budget_tokens")
        if not isinstance(budget, int) or budget < 1024 or budget >= max_tokens:
            raise Rejected(
                400,
                "invalid_request_error",
                "thinking.budget_tokens: must be at least 1024 and less than max_tokens",
            )
        return "enabled"
    raise Rejected(
        400, "invalid_request_error", "thinking.type: Input should be 'enabled', 'adaptive' or 'disabled'"
    )


def _output_config(config: Any) -> None:
    if config is None:
        return
    if not isinstance(config, dict) or set(config) - {"format", "effort"}:
        raise Rejected(400, "invalid_request_error", "output_config: Extra inputs are not permitted")
    if config.get("effort") not in (None, "low", "medium", "high", "xhigh", "max"):
        raise Rejected(
            400, "invalid_request_error", "output_config.effort: Input should be a valid effort level"
        )
    fmt = config.get("format")
    if fmt is None:
        return
    if (
        not isinstance(fmt, dict)
        or fmt.get("type") != "json_schema"
        or not isinstance(fmt.get("schema"), dict)
    ):
        raise Rejected(
            400, "invalid_request_error", "output_config.format: a json_schema format needs a schema"
        )
    _json_schema(fmt["schema"], "output_config.format.schema")
    _closed_objects(fmt["schema"], "output_config.format.schema")


def _cache_control(value: Any, where: str) -> None:
    if value is None:
        return
    if (
        not isinstance(value, dict)
        or value.get("type") != "ephemeral"
        or value.get("ttl", "5m") not in ("5m", "1h")
    ):
        raise Rejected(
            400, "invalid_request_error", f"{where}.cache_control: Input should be {{'type': 'ephemeral'}}"
        )


def _cache_breakpoints(body: dict[str, Any]) -> int:
    return len([b for b in _cacheable_blocks(body) if isinstance(b, dict) and b.get("cache_control")])


def _cacheable_blocks(body: dict[str, Any]) -> list[Any]:
    """Every block in prompt order: tools, then system, then messages."""
    blocks: list[Any] = list(body.get("tools", []))
    system = body.get("system")
    blocks += [{"type": "text", "text": system}] if isinstance(system, str) else list(system or [])
    for message in body.get("messages", []):
        content = message.get("content")
        blocks += [{"type": "text", "text": content}] if isinstance(content, str) else list(content or [])
    return blocks


def _json_schema(schema: dict[str, Any], where: str) -> None:
    try:
        jsonschema.Draft202012Validator.check_schema(schema)
    except jsonschema.SchemaError as exc:
        raise Rejected(
            400, "invalid_request_error", f"{where}: JSON schema is invalid: {exc.message}"
        ) from None


def _closed_objects(schema: Any, where: str, strict_required: bool = False) -> None:
    """Structured outputs' rule: every object schema says additionalProperties: false (and, for
    OpenAI's strict mode, lists every property as required)."""
    if isinstance(schema, dict):
        if schema.get("type") == "object":
            if schema.get("additionalProperties") is not False:
                raise Rejected(
                    400,
                    "invalid_request_error",
                    f"{where}: 'additionalProperties' is required to be supplied and to be false",
                )
            if strict_required and set(schema.get("required", [])) != set(schema.get("properties", {})):
                raise Rejected(
                    400,
                    "invalid_request_error",
                    f"{where}: 'required' is required to be supplied and to be an array including every key "
                    "in properties",
                )
        for key, value in schema.items():
            _closed_objects(value, f"{where}.{key}", strict_required)
    elif isinstance(schema, list):
        for i, value in enumerate(schema):
            _closed_objects(value, f"{where}.{i}", strict_required)


class PromptCache:
    """The service's prompt cache: prefixes up to a breakpoint, by hash, for five minutes."""

    TTL_S = 300.0

    def __init__(self) -> None:
        self.entries: dict[str, float] = {}
        self.writes = 0
        self.reads = 0

    def account(self, body: dict[str, Any], min_tokens: int) -> tuple[int, int, int]:
        """(uncached input, cache read, cache write) tokens of a request."""
        blocks = _cacheable_blocks(body)
        total = approx_tokens(json.dumps(blocks, sort_keys=True))
        now = time.monotonic()
        read = write = 0
        points = [i for i, b in enumerate(blocks) if isinstance(b, dict) and b.get("cache_control")]
        for i in reversed(points):
            prefix = json.dumps(blocks[: i + 1], sort_keys=True)
            tokens, digest = approx_tokens(prefix), hashlib.sha256(prefix.encode()).hexdigest()
            if self.entries.get(digest, 0.0) > now:
                read = tokens
                self.entries[digest] = now + self.TTL_S
                break
            if i == points[-1] and tokens >= min_tokens:
                write = tokens
                self.entries[digest] = now + self.TTL_S
        if read and write:
            write -= read
        self.reads += read > 0
        self.writes += write > 0
        return total - read - write, read, write


def _anthropic_answer(
    body: dict[str, Any], model: ClaudeModel, reply: Reply, cache: PromptCache
) -> dict[str, Any]:
    choice = body.get("tool_choice") or {}
    tool = choice.get("name") if choice.get("type") == "tool" else None
    if choice.get("type") == "any":
        tool = body["tools"][0]["name"]
    fmt = (body.get("output_config") or {}).get("format")
    content: list[dict[str, Any]] = []
    if _thinking(body.get("thinking"), model, body["max_tokens"]) != "off" and not tool:
        content.append({"type": "thinking", "thinking": "", "signature": secrets.token_hex(16)})
    limit = body["max_tokens"]
    stop: str | None
    if reply.refuse:
        stop, output = "refusal", 12
    elif tool:
        if reply.plan is None:
            raise ScriptError("a forced tool call answers with tool input, not text")
        payload, stop, output = _fit_object(reply.plan, limit)
        content.append(
            {"type": "tool_use", "id": "toolu_" + secrets.token_hex(12), "name": tool, "input": payload}
        )
        stop = stop or "tool_use"
    else:
        if fmt is not None:
            if reply.plan is None:
                raise ScriptError("structured output answers with JSON that follows the schema")
            jsonschema.validate(reply.plan, fmt["schema"])
        words = json.dumps(reply.plan) if reply.plan is not None else str(reply.text)
        said, stop, output = _fit_text(words, limit)
        content.append({"type": "text", "text": said})
        stop = stop or "end_turn"
    uncached, read, write = cache.account(body, model.min_cache)
    return {
        "id": "msg_" + secrets.token_hex(12),
        "type": "message",
        "role": "assistant",
        "model": model.served_as,
        "content": content,
        "stop_reason": stop,
        "stop_sequence": None,
        "usage": {
            "input_tokens": uncached,
            "output_tokens": output,
            "cache_creation_input_tokens": write,
            "cache_read_input_tokens": read,
            "cache_creation": {"ephemeral_5m_input_tokens": write, "ephemeral_1h_input_tokens": 0},
            "service_tier": "standard",
        },
    }


def _fit_text(words: str, limit: int) -> tuple[str, str | None, int]:
    """The text, or as much of it as limit tokens hold: (text, "max_tokens" if cut, tokens)."""
    tokens = approx_tokens(words)
    if tokens <= limit:
        return words, None, tokens
    pieces = re.findall(r"\w+|[^\w\s]|\s+", words)
    kept, count = [], 0
    for piece in pieces:
        count += not piece.isspace()
        if count > limit:
            break
        kept.append(piece)
    return "".join(kept), "max_tokens", limit


def _fit_object(answer: dict[str, Any], limit: int) -> tuple[dict[str, Any], str | None, int]:
    """A tool input cut off at the limit: the lists as far as they got, which still parses."""
    tokens = approx_tokens(json.dumps(answer))
    if tokens <= limit:
        return answer, None, tokens
    cut = dict(answer)
    for name, value in answer.items():
        if isinstance(value, list):
            keep = max(len(value) * limit // max(tokens, 1) - 1, 0)
            cut[name] = value[:keep]
    return cut, "max_tokens", limit


# --- OpenAI-compatible servers ---------------------------------------------------------------------


@dataclass(frozen=True)
class Profile:
    """What one OpenAI-compatible server accepts, from its documentation."""

    prefix: str
    key: str
    """required, optional (only when the server was started with a key) or ignored."""
    models: dict[str, str] | None
    """Model names served, and the id each is answered with; None answers any name as given."""
    token_params: tuple[str, ...]
    json_schema: bool = True
    cached_tokens: bool = False
    max_output: int = 32_768
    model_max_output: tuple[tuple[str, int], ...] = ()
    """Models whose output limit is not max_output."""
    unknown_model: tuple[int, dict[str, Any]] = (404, {})


PROFILES = {
    "openai": Profile(
        "/v1",
        "required",
        {
            "gpt-4o": "gpt-4o-2024-08-06",
            "gpt-4o-mini": "gpt-4o-mini-2024-07-18",
            "o3": "o3-2025-04-16",
            "gpt-5": "gpt-5-2025-08-07",
        },
        ("max_tokens", "max_completion_tokens"),
        cached_tokens=True,
        max_output=16_384,
        model_max_output=(("gpt-5", 128_000), ("o3", 100_000)),
        unknown_model=(
            404,
            {
                "error": {
                    "message": "The model `{m}` does not exist or you do not have access to it.",
                    "type": "invalid_request_error",
                    "param": None,
                    "code": "model_not_found",
                }
            },
        ),
    ),
    "gemini": Profile(
        "/v1beta/openai",
        "required",
        {"gemini-2.5-flash": "gemini-2.5-flash", "gemini-2.5-pro": "gemini-2.5-pro"},
        ("max_tokens", "max_completion_tokens"),
        max_output=65_536,
        unknown_model=(
            404,
            {
                "error": {
                    "message": "models/{m} is not found for API version v1beta",
                    "type": "NOT_FOUND",
                    "code": 404,
                }
            },
        ),
    ),
    "ollama": Profile(
        "/v1",
        "ignored",
        {"llama3.1:8b": "llama3.1:8b", "qwen2.5:7b": "qwen2.5:7b"},
        ("max_tokens",),
        unknown_model=(
            404,
            {
                "error": {
                    "message": 'model "{m}" not found, try pulling it first',
                    "type": "api_error",
                    "param": None,
                    "code": None,
                }
            },
        ),
    ),
    "llamacpp": Profile("/v1", "optional", None, ("max_tokens",)),
    "vllm": Profile(
        "/v1",
        "optional",
        {"Qwen/Qwen2.5-7B-Instruct": "Qwen/Qwen2.5-7B-Instruct"},
        ("max_tokens", "max_completion_tokens"),
        unknown_model=(
            404,
            {
                "object": "error",
                "message": "The model `{m}` does not exist.",
                "type": "NotFoundError",
                "param": None,
                "code": 404,
            },
        ),
    ),
}
REASONING = re.compile(r"^(o\d|gpt-5)")
GEMINI_BAD_KEY = [
    {
        "error": {
            "code": 400,
            "message": "API key not valid. Please pass a valid API key.",
            "status": "INVALID_ARGUMENT",
            "details": [
                {
                    "@type": "type.googleapis.com/google.rpc.ErrorInfo",
                    "reason": "API_KEY_INVALID",
                    "domain": "googleapis.com",
                }
            ],
        }
    }
]
"""Gemini's answer to a missing or wrong key: HTTP 400, not 401, wrapped in a list."""
OPENAI_FIELDS = {
    "model", "messages", "max_tokens", "max_completion_tokens", "response_format", "temperature",
    "top_p", "n", "stream", "stop", "seed", "tools", "tool_choice", "reasoning_effort", "user",
    "metadata", "store", "frequency_penalty", "presence_penalty", "logprobs",
}  # fmt: skip


def _openai_validate(body: Any, profile: Profile) -> str:
    """The id the model answers with."""
    if not isinstance(body, dict):
        raise Rejected(400, "invalid_request_error", "We could not parse the JSON body of your request.")
    for name in body:
        if name not in OPENAI_FIELDS:
            raise Rejected(400, "invalid_request_error", f"Unrecognized request argument supplied: {name}")
    if not isinstance(body.get("model"), str):
        raise Rejected(400, "invalid_request_error", "you must provide a model parameter")
    messages = body.get("messages")
    if not isinstance(messages, list) or not messages:
        raise Rejected(
            400, "invalid_request_error", "'messages' must contain at least one message", "empty_array"
        )
    for i, message in enumerate(messages):
        if not isinstance(message, dict) or message.get("role") not in (
            "system",
            "developer",
            "user",
            "assistant",
            "tool",
        ):
            raise Rejected(
                400, "invalid_request_error", f"Invalid value for 'messages[{i}].role'", "invalid_value"
            )
        if not isinstance(message.get("content"), str):
            raise Rejected(
                400, "invalid_request_error", f"Invalid type for 'messages[{i}].content'", "invalid_type"
            )
    model = body["model"]
    served = model if profile.models is None else profile.models.get(model)
    if served is None:
        status, error = profile.unknown_model
        raise Rejected(status, "", json.dumps(error).replace("{m}", model), "raw")
    reasoning = bool(REASONING.match(model)) and profile is PROFILES["openai"]
    if "max_tokens" in body and reasoning:
        raise Rejected(
            400,
            "invalid_request_error",
            "Unsupported parameter: 'max_tokens' is not supported with this model. "
            "Use 'max_completion_tokens' instead.",
            "unsupported_parameter",
        )
    for name in ("max_tokens", "max_completion_tokens"):
        value = body.get(name)
        if value is None:
            continue
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise Rejected(
                400,
                "invalid_request_error",
                f"Invalid '{name}': integer below minimum value.",
                "integer_below_min_value",
            )
        most = dict(profile.model_max_output).get(model, profile.max_output)
        if value > most:
            raise Rejected(
                400,
                "invalid_request_error",
                f"{name} is too large: {value}. This model supports at most {most} completion "
                f"tokens, whereas you provided {value}.",
                "invalid_value",
            )
    _response_format(body.get("response_format"), messages, profile)
    return served


def _response_format(fmt: Any, messages: list[dict[str, Any]], profile: Profile) -> None:
    if fmt is None:
        return
    kind = fmt.get("type") if isinstance(fmt, dict) else None
    if kind == "json_schema" and not profile.json_schema:
        raise Rejected(400, "invalid_request_error", "response_format type 'json_schema' is not supported")
    if kind == "json_object":
        if not any("json" in m["content"].lower() for m in messages):
            raise Rejected(
                400,
                "invalid_request_error",
                "'messages' must contain the word 'json' in some form, to use 'response_format' of type "
                "'json_object'.",
            )
        return
    if kind == "json_schema":
        spec = fmt.get("json_schema")
        if not isinstance(spec, dict) or not TOOL_NAME_RE.match(str(spec.get("name", ""))):
            raise Rejected(
                400,
                "invalid_request_error",
                "Missing required parameter: 'response_format.json_schema.name'.",
            )
        schema = spec.get("schema")
        if not isinstance(schema, dict) or schema.get("type") != "object":
            raise Rejected(
                400,
                "invalid_request_error",
                "Invalid schema for response_format 'plan': schema must be a JSON Schema of "
                "'type: \"object\"'",
            )
        _json_schema(schema, "response_format.json_schema.schema")
        if spec.get("strict"):
            _closed_objects(schema, "response_format.json_schema.schema", strict_required=True)
        return
    if kind != "text":
        raise Rejected(400, "invalid_request_error", "Invalid value: 'response_format.type'", "invalid_value")


def _openai_answer(
    body: dict[str, Any], served: str, reply: Reply, profile: Profile, seen: set[str]
) -> dict[str, Any]:
    fmt = body.get("response_format") or {}
    limit = body.get("max_tokens") or body.get("max_completion_tokens") or profile.max_output
    if "max_tokens" not in profile.token_params and "max_tokens" in body:
        limit = profile.max_output
    if "max_completion_tokens" not in profile.token_params and "max_completion_tokens" in body:
        limit = profile.max_output  # the server ignores what it does not know
    message: dict[str, Any] = {"role": "assistant", "content": None, "refusal": None}
    if reply.refuse:
        finish, output = ("stop", 10) if fmt.get("type") == "json_schema" else ("content_filter", 0)
        if fmt.get("type") == "json_schema":
            message["refusal"] = "I'm sorry, I can't help with that."
    else:
        if fmt.get("type") == "json_schema":
            if reply.plan is None:
                raise ScriptError("strict structured outputs answer with JSON that follows the schema")
            jsonschema.validate(reply.plan, fmt["json_schema"]["schema"])
        if fmt.get("type") == "json_object" and reply.plan is None:
            json.loads(str(reply.text))  # JSON mode always answers valid JSON, or the script is wrong
        words = json.dumps(reply.plan) if reply.plan is not None else str(reply.text)
        said, cut, output = _fit_text(words, limit)
        message["content"] = said
        finish = "length" if cut else "stop"
    prompt_text = "\n".join(m["content"] for m in body["messages"])
    prompt_tokens = approx_tokens(prompt_text)
    system = body["messages"][0]["content"]
    cached = 0
    if profile.cached_tokens and prompt_tokens >= 1024 and system in seen:
        cached = approx_tokens(system) // 128 * 128
    seen.add(system)
    usage: dict[str, Any] = {
        "prompt_tokens": prompt_tokens,
        "completion_tokens": output,
        "total_tokens": prompt_tokens + output,
    }
    if profile.cached_tokens:
        usage["prompt_tokens_details"] = {"cached_tokens": cached, "audio_tokens": 0}
        usage["completion_tokens_details"] = {"reasoning_tokens": 0, "audio_tokens": 0}
    return {
        "id": "chatcmpl-" + secrets.token_hex(12),
        "object": "chat.completion",
        "created": int(time.time()),
        "model": served,
        "choices": [{"index": 0, "message": message, "logprobs": None, "finish_reason": finish}],
        "usage": usage,
        "system_fingerprint": "fp_" + secrets.token_hex(5),
    }


def _masked(key: str) -> str:
    return key[:5] + "*" * max(len(key) - 9, 3) + key[-4:]


# --- the server ------------------------------------------------------------------------------------


@dataclass
class Seen:
    path: str
    headers: dict[str, str]
    body: Any
    status: int = 0


class LlmServer:
    """Answers valid requests with the scripted behaviours in order; keeps every request it saw,
    with the status it answered."""

    def __init__(
        self,
        script: list[Reply | Fail],
        *,
        profile: str = "openai",
        api_key: str | None = TEST_KEY,
        json_schema: bool = True,
    ) -> None:
        self.script = list(script)
        self.profile = PROFILES[profile]
        if not json_schema:
            self.profile = dataclasses.replace(self.profile, json_schema=False)
        self.api_key = api_key
        """The key the server expects; None for a server started without one."""
        self.requests: list[Seen] = []
        self.cache = PromptCache()
        self._openai_seen: set[str] = set()
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("content-length", 0))
                raw = self.rfile.read(length)
                headers = {k.lower(): v for k, v in self.headers.items()}
                try:
                    body = json.loads(raw or b"null")
                except json.JSONDecodeError:
                    body = None
                status, answer, extra, delay = server.handle(self.path, headers, body)
                time.sleep(delay)
                data = json.dumps(answer).encode()
                try:
                    self.send_response(status)
                    self.send_header("content-type", "application/json")
                    self.send_header("content-length", str(len(data)))
                    for name, value in extra.items():
                        self.send_header(name, value)
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up waiting, as a timeout test wants

            def log_message(self, *args: object) -> None:
                pass

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._httpd.server_address[1]}"
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)

    def handle(self, path: str, headers: dict[str, str], body: Any) -> tuple[int, Any, dict[str, str], float]:
        seen = Seen(path, headers, body)
        with self._lock:
            self.requests.append(seen)
            try:
                if path == "/v1/messages":
                    status, answer, extra, delay = self._anthropic(headers, body)
                elif path == self.profile.prefix + "/chat/completions":
                    status, answer, extra, delay = self._openai(headers, body)
                else:
                    status, answer, extra, delay = 404, {"error": {"message": f"Not found: {path}"}}, {}, 0.0
            except ScriptError as exc:
                status, answer, extra, delay = (
                    500,
                    {"error": {"message": f"stand-in script error: {exc}"}},
                    {},
                    0.0,
                )
            seen.status = status
            return status, answer, extra, delay

    def _next(self) -> Reply | Fail:
        if not self.script:
            raise ScriptError("the script ran out of answers")
        return self.script.pop(0)

    def _anthropic(self, headers: dict[str, str], body: Any) -> tuple[int, Any, dict[str, str], float]:
        request_id = "req_" + secrets.token_hex(12)
        try:
            # A key goes in x-api-key, or (from anthropic-version 2026-10-21, as the SDK sends it) in
            # Authorization: Bearer; never in both.
            bearer = headers.get("authorization", "")
            keys = [
                k for k in (headers.get("x-api-key"), bearer.removeprefix("Bearer ") if bearer else None) if k
            ]
            if not keys:
                raise Rejected(401, "authentication_error", "x-api-key header is required")
            if len(keys) > 1:
                raise Rejected(
                    401, "authentication_error", "send the key in x-api-key or Authorization, not both"
                )
            if keys[0] != self.api_key:
                raise Rejected(401, "authentication_error", "invalid x-api-key")
            if not headers.get("anthropic-version"):
                raise Rejected(400, "invalid_request_error", "anthropic-version: header is required")
            model = _anthropic_validate(body)
        except Rejected as exc:
            return self._anthropic_error(exc.status, exc.type, exc.message, request_id, None, None)
        step = self._next()
        if isinstance(step, Fail):
            status, answer, extra, _ = self._anthropic_error(
                step.status, step.type, step.message, request_id, step.retry_after_s, step.should_retry
            )
            return status, answer, extra, step.delay_s
        answer = _anthropic_answer(body, model, step, self.cache)
        return 200, answer, {"request-id": request_id}, step.delay_s

    @staticmethod
    def _anthropic_error(
        status: int,
        kind: str,
        message: str,
        request_id: str,
        retry_after: int | None,
        should_retry: bool | None,
    ) -> tuple[int, Any, dict[str, str], float]:
        headers = {"request-id": request_id}
        if retry_after is not None:
            headers["retry-after"] = str(retry_after)
        retry = should_retry if should_retry is not None else status in (408, 409, 429) or status >= 500
        headers["x-should-retry"] = "true" if retry else "false"
        body = {
            "type": "error",
            "error": {"type": kind, "message": message or kind},
            "request_id": request_id,
        }
        return status, body, headers, 0.0

    def _openai(self, headers: dict[str, str], body: Any) -> tuple[int, Any, dict[str, str], float]:
        request_id = "req_" + secrets.token_hex(16)
        extra = {"x-request-id": request_id}
        auth = headers.get("authorization", "")
        key = auth.removeprefix("Bearer ") if auth.startswith("Bearer ") else ""
        try:
            needed = self.profile.key == "required" or (self.profile.key == "optional" and self.api_key)
            if needed and key != self.api_key and self.profile is PROFILES["gemini"]:
                raise Rejected(400, "", json.dumps(GEMINI_BAD_KEY), "raw")
            if needed and not key:
                raise Rejected(
                    401,
                    "invalid_request_error",
                    "You didn't provide an API key. You need to provide your API key in an Authorization "
                    "header using Bearer auth (i.e. Authorization: Bearer YOUR_KEY).",
                )
            if needed and key != self.api_key:
                raise Rejected(
                    401,
                    "invalid_request_error",
                    f"Incorrect API key provided: {_masked(key)}. You can find your API key at "
                    "https://platform.openai.com/account/api-keys.",
                    "invalid_api_key",
                )
            served = _openai_validate(body, self.profile)
        except Rejected as exc:
            if exc.code == "raw":
                return exc.status, json.loads(exc.message), extra, 0.0
            error = {"message": exc.message, "type": exc.type, "param": None, "code": exc.code}
            return exc.status, {"error": error}, extra, 0.0
        step = self._next()
        if isinstance(step, Fail):
            if step.retry_after_s is not None:
                extra["retry-after"] = str(step.retry_after_s)
            if step.should_retry is not None:
                extra["x-should-retry"] = "true" if step.should_retry else "false"
            error = {"message": step.message or step.type, "type": step.type, "param": None, "code": None}
            return step.status, {"error": error}, extra, step.delay_s
        answer = _openai_answer(body, served, step, self.profile, self._openai_seen)
        return 200, answer, extra, step.delay_s

    def answered(self) -> list[Seen]:
        return [r for r in self.requests if r.status == 200]

    def __enter__(self) -> LlmServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
