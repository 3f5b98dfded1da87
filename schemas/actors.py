"""The actors' names: who publishes and answers on the bus, part of the contract with keys.py.
Each name's module, help and options are in actors/registry.py."""

from __future__ import annotations

import re

NAMES = ("sim", "camera", "vision", "planner", "coordsync", "drone", "recorder", "view")
MANY = frozenset({"camera"})
"""The actors that may run more than once on a site, each copy under a name of its own
(`camera-oblique`)."""
INSTANCE = re.compile(r"[a-z0-9_]{1,32}")
"""An instance's own part of its name: it becomes part of a key expression, a file name and a
certificate's role, so it is kept plain."""


class ActorNameError(ValueError):
    pass


def kind_of(name: str) -> str:
    """The actor that a running actor's name is of: `camera-oblique` is a camera."""
    return name.split("-", 1)[0]


def instance_of(name: str) -> str:
    """The instance part of a running actor's name: `oblique` of `camera-oblique`; "" for none."""
    return name.partition("-")[2]


def check_name(name: str) -> str:
    """The actor a running actor's name is of (`vision`, or `camera` for `camera-oblique`), or
    an error that says what is wrong with the name."""
    kind, instance = kind_of(name), instance_of(name)
    if kind not in NAMES:
        raise ActorNameError(f"unknown actor {name!r}; known: {', '.join(NAMES)}")
    if "-" in name and kind not in MANY:
        many = ", ".join(sorted(MANY))
        raise ActorNameError(
            f"{name!r}: only {many} may run more than once on a site, so {kind} has no instances"
        )
    if "-" in name and not INSTANCE.fullmatch(instance):
        raise ActorNameError(
            f"{name!r}: an instance's name after {kind}- is 1 to 32 of a-z, 0-9 and _, not {instance!r}"
        )
    return kind
