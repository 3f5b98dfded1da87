"""Token use and what it costs, priced by model family, so that the dated ids the APIs answer with
(claude-haiku-4-5-20251001, gpt-4o-2024-08-06) find their price."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import msgspec


class Price(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """US dollars per million tokens."""

    input_per_mtok: float
    output_per_mtok: float
    cache_read_per_mtok: float | None = None
    """None: cache reads are charged at the input rate, which never undercounts."""
    cache_write_per_mtok: float | None = None
    """None: cache writes are charged at the input rate (OpenAI-compatible APIs charge no more)."""


def _anthropic(base_in: float, base_out: float) -> Price:
    # Anthropic's prompt-caching prices: reads 0.1x the input rate, 5-minute writes 1.25x.
    return Price(base_in, base_out, round(base_in * 0.1, 4), round(base_in * 1.25, 4))


# From the providers' price lists. A key prices the id that is the key itself, or the key followed
# by a date ("-20251001", "-2024-08-06"); any other id is unpriced rather than priced as a cousin.
DEFAULT_PRICES: dict[str, Price] = {
    "claude-fable-5": _anthropic(10.0, 50.0),
    "claude-mythos-5": _anthropic(10.0, 50.0),
    "claude-opus-4-8": _anthropic(5.0, 25.0),
    "claude-opus-4-7": _anthropic(5.0, 25.0),
    "claude-opus-4-6": _anthropic(5.0, 25.0),
    "claude-opus-4-5": _anthropic(5.0, 25.0),
    "claude-opus-4-1": _anthropic(15.0, 75.0),
    "claude-sonnet-5": _anthropic(3.0, 15.0),
    "claude-sonnet-4-6": _anthropic(3.0, 15.0),
    "claude-sonnet-4-5": _anthropic(3.0, 15.0),
    "claude-haiku-4-5": _anthropic(1.0, 5.0),
    "gpt-4o": Price(2.5, 10.0, cache_read_per_mtok=1.25),
    "gpt-4o-mini": Price(0.15, 0.6, cache_read_per_mtok=0.075),
    "gpt-4.1": Price(2.0, 8.0, cache_read_per_mtok=0.5),
    "gpt-4.1-mini": Price(0.4, 1.6, cache_read_per_mtok=0.1),
    "gpt-4.1-nano": Price(0.1, 0.4, cache_read_per_mtok=0.025),
    "gpt-5": Price(1.25, 10.0, cache_read_per_mtok=0.125),
    "gpt-5-mini": Price(0.25, 2.0, cache_read_per_mtok=0.025),
    "gpt-5-nano": Price(0.05, 0.4, cache_read_per_mtok=0.005),
    "o3": Price(2.0, 8.0, cache_read_per_mtok=0.5),
    "gemini-2.5-pro": Price(1.25, 10.0),
    "gemini-2.5-flash": Price(0.3, 2.5),
    "gemini-2.5-flash-lite": Price(0.1, 0.4),
}

_DATE = re.compile(r"-(?:\d{8}|\d{4}-\d{2}-\d{2})$")


def price_for(model: str, prices: Mapping[str, Price]) -> Price | None:
    """The price of a model id: its own, or its family's once the date is taken off."""
    return prices.get(model) or prices.get(_DATE.sub("", model))


@dataclass
class Usage:
    """Tokens of one answer, each counted once: input_tokens excludes what was read from or written
    to the cache."""

    input_tokens: int = 0
    output_tokens: int = 0
    cache_read_tokens: int = 0
    cache_write_tokens: int = 0

    def add(self, other: Usage) -> None:
        self.input_tokens += other.input_tokens
        self.output_tokens += other.output_tokens
        self.cache_read_tokens += other.cache_read_tokens
        self.cache_write_tokens += other.cache_write_tokens

    def cost_usd(self, price: Price) -> float:
        read = price.input_per_mtok if price.cache_read_per_mtok is None else price.cache_read_per_mtok
        write = price.input_per_mtok if price.cache_write_per_mtok is None else price.cache_write_per_mtok
        return (
            self.input_tokens * price.input_per_mtok
            + self.output_tokens * price.output_per_mtok
            + self.cache_read_tokens * read
            + self.cache_write_tokens * write
        ) / 1e6
