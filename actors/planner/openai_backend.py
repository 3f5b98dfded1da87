"""Any OpenAI-compatible chat completions endpoint: OpenAI, Gemini's OpenAI endpoint, vLLM,
llama.cpp's server and Ollama.

The plan comes back as JSON text. Strict structured outputs (response_format json_schema) are asked
for first; a server that refuses them gets JSON mode instead, from then on. No key is ever sent
that the user did not set, and a remote endpoint without a key is a clear error before any request.
"""

from __future__ import annotations

import logging
import os
import re
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from llmdrone.actors.planner.backends import Answer, Stop
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.errors import LlmRejected, PlanningError
from llmdrone.actors.planner.llm import (
    CONNECT_TIMEOUT_S,
    Call,
    Provider,
    attempt_timeout,
    call_with_retries,
)
from llmdrone.actors.planner.pricing import Usage
from llmdrone.actors.planner.prompt import PlanningContext, plan_schema, system_prompt
from llmdrone.base.net import is_loopback

log = logging.getLogger(__name__)
OPENAI_HOST = "api.openai.com"
# OpenAI's reasoning models refuse max_tokens and spend part of the limit on reasoning.
REASONING_MODELS = re.compile(r"^(o\d|gpt-5)")
STOPS: dict[str, Stop] = {"length": "truncated", "content_filter": "refused"}


def normalise_base_url(url: str) -> str:
    """The API root that the SDK appends /chat/completions to: "/v1" when the URL has no path, and
    without a pasted "/chat/completions"."""
    parts = urlsplit(url.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise PlanningError(f"the openai planner's base_url {url!r} is not an http:// or https:// URL")
    path = parts.path.rstrip("/")
    path = path.removesuffix("/chat/completions").removesuffix("/completions")
    return urlunsplit((parts.scheme, parts.netloc, path or "/v1", "", ""))


def is_local(url: str) -> bool:
    return is_loopback(urlsplit(url).hostname or "")


def key_variable(setting: str, base_url: str) -> str:
    """The environment variable to read the key from, or "" for no key."""
    if setting != "auto":
        return setting
    if urlsplit(base_url).hostname == OPENAI_HOST:
        return "OPENAI_API_KEY"
    if is_local(base_url):
        return ""
    raise PlanningError(
        f"the openai planner sends no key to {_shown(base_url)} unless told which: set api_key_env in "
        'the planner config (GEMINI_API_KEY for Gemini, say), or api_key_env = "" for a server that '
        "needs none"
    )


def _shown(url: str) -> str:
    """The URL without any user name or password in it, for messages and logs."""
    parts = urlsplit(url)
    return urlunsplit(parts._replace(netloc=parts.netloc.rpartition("@")[2]))


def token_param(setting: str, base_url: str) -> str:
    """OpenAI's own API takes max_completion_tokens (its reasoning models refuse max_tokens); the
    compatible servers take max_tokens."""
    if setting != "auto":
        return setting
    return "max_completion_tokens" if urlsplit(base_url).hostname == OPENAI_HOST else "max_tokens"


class OpenAIBackend:
    name = "openai"

    def __init__(self, config: PlannerConfig) -> None:
        self.settings = settings = config.openai
        self.base_url = normalise_base_url(settings.base_url)
        key_env = key_variable(settings.api_key_env, self.base_url)
        key = os.environ.get(key_env, "") if key_env else ""
        if not key and key_env:
            raise PlanningError(
                f"the openai planner needs ${key_env} to use {_shown(self.base_url)}. A server on this "
                'machine needs no key; for a server of your own elsewhere, set api_key_env = "" in the '
                "planner config to send none"
            )
        import openai  # loaded only when this backend is used, which takes seconds

        self.system = system_prompt("json", config.prompt, config.plan_format)
        self.schema = plan_schema(config.plan_format)
        self.output = settings.output
        self.max_answer_tokens = settings.max_answer_tokens
        self._token_param = token_param(settings.token_param, self.base_url)
        self._reasoning = bool(REASONING_MODELS.match(settings.model))
        self._provider = Provider(
            name=f"the OpenAI-compatible API at {_shown(self.base_url)}",
            status_error=openai.APIStatusError,
            timeout_error=openai.APITimeoutError,
            connection_error=openai.APIConnectionError,
            key_env=key_env or "(no key)",
            secrets=(key,),
        )
        # The SDK insists on a key; with none, a placeholder satisfies it and the header is omitted.
        self._client = openai.OpenAI(base_url=self.base_url, api_key=key or "unsent", max_retries=0)
        self._headers: dict[str, Any] = {} if key else {"Authorization": openai.Omit()}
        self._timeout = openai.Timeout

    def answer_budget(self, grid: int) -> int:
        """Room for every cell of the pad, ~12 tokens each, the rest of the plan, and reasoning."""
        wanted = self.settings.max_tokens or 1024 + 12 * grid * grid + (4096 if self._reasoning else 0)
        return min(wanted, self.max_answer_tokens)

    def ask(self, prompt: str, ctx: PlanningContext, call: Call) -> Answer:
        try:
            response = self._create(prompt, call)
        except LlmRejected as exc:
            about_format = "response_format" in str(exc) or "json_schema" in str(exc)
            if self.output != "json_schema" or not about_format:
                raise
            log.warning(
                "%s refused structured outputs; asking for JSON mode from now on", _shown(self.base_url)
            )
            self.output = "json_object"
            response = self._create(prompt, call)
        if not response.choices:
            raise PlanningError(f"{self._provider.name} answered with no choices")
        choice = response.choices[0]
        message = choice.message
        refusal = getattr(message, "refusal", None)
        usage = response.usage
        cached = getattr(getattr(usage, "prompt_tokens_details", None), "cached_tokens", None) or 0
        return Answer(
            refusal or message.content or "",
            response.model or self.settings.model,
            Usage(
                input_tokens=(usage.prompt_tokens - cached) if usage else 0,
                output_tokens=usage.completion_tokens if usage else 0,
                cache_read_tokens=cached,
            ),
            stop="refused" if refusal else STOPS.get(choice.finish_reason or "", "end"),
            stop_reason=choice.finish_reason or "",
        )

    def _create(self, prompt: str, call: Call) -> Any:
        request: dict[str, Any] = {
            "model": self.settings.model,
            "messages": [{"role": "system", "content": self.system}, {"role": "user", "content": prompt}],
            self._token_param: call.max_tokens,
        }
        if self.output == "json_schema":
            request["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": "plan", "strict": True, "schema": self.schema},
            }
        elif self.output == "json_object":
            request["response_format"] = {"type": "json_object"}
        return call_with_retries(
            lambda timeout: self._client.chat.completions.create(
                **request,
                timeout=self._timeout(timeout, connect=min(CONNECT_TIMEOUT_S, timeout)),
                extra_headers=self._headers,
            ),
            call,
            self._provider,
            max_retries=self.settings.max_retries,
            timeout_s=attempt_timeout(self.settings.timeout_s, call.max_tokens),
        )
