"""Wire encoding (msgpack), JSON for the recorder, and JSON schemas."""

from __future__ import annotations

import functools
from typing import Any, TypeVar

import msgspec

from llmdrone.base.errors import LlmDroneError

from .messages import Message

T = TypeVar("T", bound=Message)

_encoder = msgspec.msgpack.Encoder()
_json_encoder = msgspec.json.Encoder()


class DecodeError(LlmDroneError):
    """A payload that is not a valid message of the expected type."""


def encode(msg: Message) -> bytes:
    return _encoder.encode(msg)


def decode(data: bytes, type_: type[T]) -> T:
    try:
        return _decoder(type_).decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(f"not a valid {type_.__name__}: {exc}") from exc


def to_json(msg: Message) -> bytes:
    return _json_encoder.encode(msg)


def from_json(data: bytes, type_: type[T]) -> T:
    try:
        return msgspec.json.decode(data, type=type_)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(f"not a valid {type_.__name__}: {exc}") from exc


@functools.cache
def json_schema(type_: type[Message]) -> dict[str, Any]:
    """The JSON schema of a message type, with its definitions kept under ``$defs``."""
    return msgspec.json.schema(type_)


@functools.cache
def _decoder(type_: type[T]) -> msgspec.msgpack.Decoder[T]:
    return msgspec.msgpack.Decoder(type_)
