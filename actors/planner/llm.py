"""What every network planner shares: one deadline per plan, attempts counted and timed one by
one, errors that name their cause, and no part of a key in any message.

The SDKs' own retries are turned off (max_retries=0) and this module retries instead, because the
SDKs obey any retry-after header, however long, and count neither attempts nor their latency.
"""

from __future__ import annotations

import random
import re
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from llmdrone.actors.planner.errors import (
    LlmAuthFailed,
    LlmDeadline,
    LlmRejected,
    LlmUnavailable,
    PlanningError,
)

T = TypeVar("T")
RETRYABLE = frozenset({408, 409, 429, 500, 502, 503, 504, 529})
SLOWEST_TOKENS_PER_S = 40.0
"""How slowly a model may write before an attempt times out: an answer of N tokens gets at least
N / 40 seconds (the SDKs assume 128K tokens in an hour, 36 per second, at worst)."""
CONNECT_TIMEOUT_S = 5.0
BACKOFF_BASE_S = 0.5
BACKOFF_CAP_S = 8.0


class Deadline:
    """The time one plan may take, over every attempt, back-off and reprompt."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self._end = time.monotonic() + seconds

    def remaining(self) -> float:
        return max(self._end - time.monotonic(), 0.0)


@dataclass(frozen=True)
class Attempt:
    """One HTTP request to a model."""

    latency_s: float
    """From sending to the answer or the failure; back-off waits are not in it."""
    outcome: str
    """"ok", or what went wrong: "http 429 rate_limit_error", "timeout", "connection"."""


@dataclass
class Call:
    """What the planner gives a backend for one answer: its deadline, its token budget, and the
    list that every attempt is appended to, failed ones too."""

    deadline: Deadline
    max_tokens: int
    attempts: list[Attempt] = field(default_factory=list)
    waited_s: float = 0.0
    """Time spent in back-off between attempts."""


@dataclass(frozen=True)
class Provider:
    """How to read one SDK's exceptions, and what to tell a user about its service."""

    name: str
    """For messages: "the Anthropic API", "the OpenAI-compatible API at http://..."."""
    status_error: type[Exception]
    timeout_error: type[Exception]
    connection_error: type[Exception]
    key_env: str
    secrets: tuple[str, ...] = ()


def attempt_timeout(timeout_s: float, max_tokens: int) -> float:
    """An attempt's timeout: the configured one, or longer where the answer may be long."""
    return max(timeout_s, max_tokens / SLOWEST_TOKENS_PER_S)


def call_with_retries(
    send: Callable[[float], T], call: Call, provider: Provider, *, max_retries: int, timeout_s: float
) -> T:
    """send(timeout) until it answers, retrying what the service says may be retried, never past
    the deadline. Each attempt gets timeout_s, or what is left of the deadline if that is less, and
    is recorded in call.attempts. send() must not take longer than the timeout it is given, so
    backends cap the connect phase too (CONNECT_TIMEOUT_S)."""
    last = ""
    for retry in range(max_retries + 1):
        remaining = call.deadline.remaining()
        if remaining <= 0:
            raise LlmDeadline(
                f"{provider.name} gave no answer within the plan's deadline of {_deadline(call)}"
            )
        timeout = min(timeout_s, remaining)
        start = time.monotonic()
        try:
            result = send(timeout)
        except provider.status_error as exc:
            status = int(getattr(exc, "status_code", 0))
            kind = error_type(getattr(exc, "body", None))
            call.attempts.append(Attempt(time.monotonic() - start, f"http {status} {kind}".strip()))
            headers = getattr(getattr(exc, "response", None), "headers", {}) or {}
            if not _should_retry(status, headers):
                raise _final_error(status, kind, getattr(exc, "body", None), provider) from None
            last = f"HTTP {status} {kind}".strip()
            wait = _retry_after(headers)
        except provider.timeout_error:
            call.attempts.append(Attempt(time.monotonic() - start, "timeout"))
            last, wait = f"no answer within {timeout:.1f} s", None
        except provider.connection_error as exc:
            call.attempts.append(Attempt(time.monotonic() - start, "connection"))
            last, wait = f"cannot connect ({redact(_cause(exc), provider.secrets)})", None
        else:
            call.attempts.append(Attempt(time.monotonic() - start, "ok"))
            return result
        if retry == max_retries:
            break
        _back_off(wait, retry, call, provider, last)
    tries = max_retries + 1
    raise LlmUnavailable(
        f"{provider.name} failed {tries} time{'s' * (tries > 1)} in a row; the last: {last}. "
        "Try again later, or raise max_retries or deadline_s in the planner config"
    )


def _back_off(wait: float | None, retry: int, call: Call, provider: Provider, last: str) -> None:
    delay = wait if wait is not None else min(BACKOFF_BASE_S * 2**retry, BACKOFF_CAP_S)
    if wait is None:
        delay *= 1 - 0.25 * random.random()  # jitter, so that several planners do not retry in step
    remaining = call.deadline.remaining()
    if delay >= remaining:
        raise LlmDeadline(
            f"{provider.name} answered {last} and asked to wait {delay:.0f} s, but only {remaining:.0f} s "
            f"of the plan's deadline of {_deadline(call)} remain"
        )
    time.sleep(delay)
    call.waited_s += delay


def _should_retry(status: int, headers: Any) -> bool:
    told = str(headers.get("x-should-retry", "")).lower()
    if told in ("true", "false"):
        return told == "true"
    return status in RETRYABLE


def _retry_after(headers: Any) -> float | None:
    """The wait the service asks for, in seconds; None when it asks for none."""
    for name, scale in (("retry-after-ms", 1e-3), ("retry-after", 1.0)):
        value = headers.get(name)
        if value is None:
            continue
        try:
            return max(float(value) * scale, 0.0)
        except ValueError:
            continue  # an HTTP date: rare, and a computed back-off serves as well
    return None


def _final_error(status: int, kind: str, body: Any, provider: Provider) -> PlanningError:
    label = f"HTTP {status}{' ' + kind if kind else ''}"
    if status in (401, 403) or _says_bad_key(body):
        # The provider's own text can quote part of the key: it is left out on purpose.
        return LlmAuthFailed(
            f"{provider.name} refused the key ({label}). Check that ${provider.key_env} holds a current key "
            "with access to the model"
        )
    detail = redact(error_message(body), provider.secrets)
    advice = {
        404: "check the model id and the base_url in the planner config",
        413: "the request is too large for the model",
    }.get(status, "the request does not fit the API; check the planner config")
    error = LlmRejected if status < 500 else LlmUnavailable
    return error(f"{provider.name} rejected the request ({label}: {detail}); {advice}")


def _inner(body: Any) -> dict[str, Any]:
    """The error object of an error body: {"error": {...}}, or Google's [{"error": {...}}]."""
    if isinstance(body, list) and body:
        body = body[0]
    inner = body.get("error", body) if isinstance(body, dict) else None
    return inner if isinstance(inner, dict) else {}


def error_type(body: Any) -> str:
    """The provider's error type from an error body of either API."""
    inner = _inner(body)
    return str(inner.get("type") or inner.get("status") or inner.get("code") or "")


def error_message(body: Any) -> str:
    message = _inner(body).get("message")
    return str(message)[:300] if message else "no detail given"


def _says_bad_key(body: Any) -> bool:
    """Gemini answers a bad key with HTTP 400 INVALID_ARGUMENT, reason API_KEY_INVALID."""
    details = _inner(body).get("details") or []
    return any(isinstance(d, dict) and d.get("reason") == "API_KEY_INVALID" for d in details)


_KEYLIKE = re.compile(
    r"\b(?:sk|key|api|AIza)[-_A-Za-z0-9]*[*.]{2,}[-_A-Za-z0-9*]*|\b(?:sk|AIza)[-_][-_A-Za-z0-9]{6,}"
)
_MASKED = re.compile(r"[-_A-Za-z0-9]*\*{3,}[-_A-Za-z0-9]*")


def redact(text: str, secrets: Iterable[str] = ()) -> str:
    """The text with every key, key-like token and masked key tail replaced by [redacted]."""
    for secret in secrets:
        if secret:
            text = text.replace(secret, "[redacted]")
    return _MASKED.sub("[redacted]", _KEYLIKE.sub("[redacted]", text))


def _cause(exc: BaseException) -> str:
    cause = exc.__cause__ or exc.__context__
    return str(cause or exc)[:200]


def _deadline(call: Call) -> str:
    return f"{call.deadline.seconds:.0f} s"
