"""The planner's settings, from a TOML file (see deploy/planner.toml). Every field has a default,
so no file is needed for the offline planner."""

from __future__ import annotations

from pathlib import Path

import msgspec


class Price(msgspec.Struct, frozen=True):
    input_per_mtok: float
    output_per_mtok: float


# US dollars per million tokens, from the providers' price lists.
DEFAULT_PRICES = {
    "claude-sonnet-4-5": Price(3.0, 15.0),
    "claude-3-5-sonnet-20241022": Price(3.0, 15.0),
    "gpt-4o": Price(2.5, 10.0),
    "gemini-1.5-pro": Price(1.25, 5.0),
}


class AnthropicSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    model: str = "claude-sonnet-4-5"
    base_url: str = ""
    """Empty for Anthropic's API (or the ANTHROPIC_BASE_URL environment variable)."""
    max_tokens: int = 2048
    timeout_s: float = 60.0
    max_retries: int = 3


class OpenAISettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    base_url: str = "https://api.openai.com/v1"
    model: str = "gpt-4o"
    api_key_env: str = "OPENAI_API_KEY"
    """The environment variable that holds the key; a local server may need none."""
    json_mode: bool = True
    """Ask for a JSON object with response_format; turn off for servers that refuse it."""
    max_tokens: int = 2048
    timeout_s: float = 60.0
    max_retries: int = 3


class ReplaySettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    file: str = ""
    """An MCAP recording whose LLM exchanges answer the prompts."""


class PlannerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    max_repairs: int = 2
    """How many times to reprompt a model after an invalid answer before failing."""
    strict: bool = False
    """Treat occupied "new" cells as a failure instead of dropping them."""
    anthropic: AnthropicSettings = AnthropicSettings()
    openai: OpenAISettings = OpenAISettings()
    replay: ReplaySettings = ReplaySettings()
    prices: dict[str, Price] = msgspec.field(default_factory=lambda: dict(DEFAULT_PRICES))


class ConfigError(ValueError):
    pass


def load_config(path: Path | None) -> PlannerConfig:
    if path is None:
        return PlannerConfig()
    try:
        return msgspec.toml.decode(path.read_bytes(), type=PlannerConfig)
    except OSError as exc:
        raise ConfigError(f"cannot read planner config {path}: {exc}") from exc
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise ConfigError(f"planner config {path} is invalid: {exc}") from exc
