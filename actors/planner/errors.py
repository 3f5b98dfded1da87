"""Why no plan could be had, one class per cause, so that callers and tests can tell them apart.
Every message is written for the user: what happened, and what to do."""

from __future__ import annotations

from llmdrone.base.errors import LlmDroneError


class PlanningError(LlmDroneError):
    """No plan could be had; the text says why."""


class LlmRejected(PlanningError):
    """The service refused the request as it was sent (400, 404, 413, 422): retrying cannot help."""


class LlmAuthFailed(PlanningError):
    """The service refused the key (401, 403)."""


class LlmUnavailable(PlanningError):
    """The service stayed unreachable, overloaded or rate-limited through every retry."""


class LlmDeadline(PlanningError):
    """The plan's deadline passed before a usable answer came."""


class TruncatedAnswer(PlanningError):
    """The model's answer was cut off at its token limit, even after the limit was raised once."""


class RefusedAnswer(PlanningError):
    """The model declined to answer (a refusal or a content filter)."""
