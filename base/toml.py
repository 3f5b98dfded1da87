"""TOML files read into msgspec types, strictly, with errors that name the file and the fault."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import msgspec

from llmdrone.base.errors import LlmDroneError

T = TypeVar("T")


def load_toml(path: Path, kind: type[T], what: str, error: type[LlmDroneError]) -> T:
    """The file at path decoded as kind (a msgspec Struct, which says which fields it takes and
    of what type), or error: "cannot read {what} {path}: ..." or "{what} {path} is not valid: ..."."""
    try:
        return msgspec.toml.decode(path.read_bytes(), type=kind)
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise error(f"{what} {path} is not valid: {exc}") from None
