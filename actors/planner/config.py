"""The planner's settings, from a TOML file (see deploy/planner.toml). Every field has a default,
so no file is needed for the offline planner."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Literal

import msgspec

from llmdrone.actors.planner.pricing import DEFAULT_PRICES, Price
from llmdrone.actors.registry import OldSpelling
from llmdrone.base.errors import LlmDroneError
from llmdrone.base.toml import load_toml

PromptVariant = Literal["default", "paper"]
PlanFormat = Literal["cells", "program"]
"""The rules the prompt gives (prompt.py): default, or the paper's (every block on the pad is
part of the design, and the model chooses the build order)."""


class AnthropicSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    model: str = "claude-sonnet-5"
    base_url: str = ""
    """Empty for Anthropic's API (or the ANTHROPIC_BASE_URL environment variable)."""
    answer: Literal["auto", "tool", "structured"] = "auto"
    """auto: a forced tool call with thinking off, or structured output for models that always think."""
    max_tokens: int = 0
    """The answer's token limit; 0 scales it with the pad. A cut-off answer raises it once."""
    timeout_s: float = 60.0
    """For each attempt."""
    max_retries: int = 3


class OpenAISettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    base_url: str = "https://api.openai.com/v1"
    model: str = "gpt-4o"
    api_key_env: str = "auto"
    """The environment variable that holds the key. auto: OPENAI_API_KEY for api.openai.com, no
    key for a server on this machine, and an error for any other server, so that an OpenAI key
    never goes to another host by default. "" sends no key."""
    output: Literal["json_schema", "json_object", "text"] = "json_schema"
    """json_schema: strict structured outputs, falling back to json_object (JSON mode) where the
    server refuses them; text: no response_format, for servers that take neither."""
    token_param: Literal["auto", "max_tokens", "max_completion_tokens"] = "auto"
    """auto: max_completion_tokens for api.openai.com, max_tokens for other servers."""
    max_tokens: int = 0
    """The answer's token limit; 0 scales it with the pad. A cut-off answer raises it once."""
    max_answer_tokens: int = 16384
    """The most the model may answer; a raised limit stops here."""
    timeout_s: float = 60.0
    """For each attempt."""
    max_retries: int = 3


class ReplaySettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    file: str = ""
    """An MCAP recording whose LLM exchanges answer the prompts."""


class PlannerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    max_repairs: int = 2
    """How many times to reprompt a model after an invalid answer before failing."""
    strict: bool = False
    """Treat occupied "new" cells as a failure instead of dropping them."""
    deadline_s: float = 180.0
    """The most one plan may take, over every attempt, back-off wait and reprompt."""
    prompt: PromptVariant = "default"
    """Which rules the prompt gives the model (prompt.py's VARIANT_RULES)."""
    plan_format: PlanFormat = "cells"
    """What a model answers with: the list of cells, or a design program (program.py) that the
    planner compiles to cells, telling the model any compile error as a repair."""
    repair: bool = True
    """False: the raw model, for comparison (`eval plans --no-repair`): no reprompt after an invalid
    answer, and an answer that needs a repair (a split design, occupied cells) is invalid."""
    best_effort: bool = False
    """The offline planner builds what it read of a request even where a number, or a word naming
    a shape, a place or a size, went unread, and says so; by default it refuses such a request.
    A build asks for it with `llmdrone build --best-effort`."""
    anthropic: AnthropicSettings = AnthropicSettings()
    openai: OpenAISettings = OpenAISettings()
    replay: ReplaySettings = ReplaySettings()
    prices: dict[str, Price] = msgspec.field(default_factory=lambda: dict(DEFAULT_PRICES))
    """US dollars per million tokens, by model family (see pricing.py)."""


class ConfigError(LlmDroneError):
    pass


def load_config(path: Path | None) -> PlannerConfig:
    if path is None:
        return PlannerConfig()
    config = load_toml(path, PlannerConfig, "the planner config", ConfigError)
    if config.deadline_s <= 0:
        raise ConfigError(f"planner config {path}: deadline_s must be above 0")
    # A [prices] table adds to the built-in prices and overrides them, family by family.
    return msgspec.structs.replace(config, prices={**DEFAULT_PRICES, **config.prices})


def add_config_argument(parser: argparse.ArgumentParser, *flags: str) -> None:
    """--planner-config, declared once for every command that plans; flags are its old spellings,
    kept for one release with a warning."""
    parser.add_argument(
        "--planner-config",
        *flags,
        action=OldSpelling,
        dest="planner_config",
        type=Path,
        default=None,
        metavar="TOML",
        help="planner settings: models, endpoints, deadline, retries, repairs, prices "
        "(see deploy/planner.toml)",
    )
