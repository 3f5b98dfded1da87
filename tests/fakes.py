"""In-memory stand-ins for the bus and the vehicle, so that actor logic runs in milliseconds.

FakeBus meets the same Bus protocol as runtime.Actor. Several FakeBus instances on one FakeNetwork
reach each other: a publish calls every matching subscriber at once, a query calls the server's
handler at once. Every message still goes through the real codec both ways, so a message that
would not survive the wire does not survive here either.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from llmdrone.actors.runtime import QueryError
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m


@dataclass
class FakeNetwork:
    subscribers: dict[str, list[tuple[keys.Topic, Callable[[Any], None]]]] = field(default_factory=dict)
    servers: dict[str, tuple[keys.Topic, Callable[[Any], m.Message]]] = field(default_factory=dict)
    published: list[tuple[str, m.Message]] = field(default_factory=list)
    logs: list[tuple[str, str, str]] = field(default_factory=list)
    """(actor, level, text) of every log line."""
    members: set[str] = field(default_factory=set)
    """Actors on the network; take one out to make it unreachable."""

    def of(self, topic: keys.Topic) -> list[Any]:
        """Every message published on a topic, in order."""
        return [msg for key, msg in self.published if key.endswith(f"/{topic.actor}/{topic.name}")]


class FakeBus:
    def __init__(self, name: str, network: FakeNetwork | None = None, site: str = "test") -> None:
        self.name = name
        self.site = site
        self.network = network or FakeNetwork()
        self.network.members.add(name)

    def publish(self, topic: keys.Topic, msg: m.Message) -> None:
        key = topic.key(self.site)
        sent = codec.decode(codec.encode(msg), topic.message)
        self.network.published.append((key, sent))
        for subscribed, handler in list(self.network.subscribers.get(key, [])):
            handler(codec.decode(codec.encode(msg), subscribed.message))

    def subscribe(
        self,
        topics: keys.Topic | Sequence[keys.Topic],
        handler: Callable[[Any], None],
        *,
        queue_size: int = 1000,
        history: bool = False,
    ) -> None:
        for topic in [topics] if isinstance(topics, keys.Topic) else topics:
            self.network.subscribers.setdefault(topic.key(self.site), []).append((topic, handler))

    def serve(self, topic: keys.Topic, handler: Callable[[Any], m.Message]) -> None:
        self.network.servers[topic.key(self.site)] = (topic, handler)

    def query(self, topic: keys.Topic, request: m.Message, *, timeout_s: float) -> Any:
        key = topic.key(self.site)
        served = self.network.servers.get(key)
        if served is None:
            raise QueryError(f"no {topic.actor} actor is running on site {self.site!r} (a fake: no wait)")
        _, handler = served
        try:
            reply = handler(codec.decode(codec.encode(request), topic.message))
        except Exception as exc:
            raise QueryError(f"{key} answered with an error: {topic.actor} failed: {exc}") from exc
        assert topic.reply is not None
        return codec.decode(codec.encode(reply), topic.reply)

    def log(self, level: str, text: str, **fields: object) -> None:
        self.network.logs.append((self.name, level, text))

    def alive(self, actor: str) -> bool:
        return actor in self.network.members

    def wait_for(self, actors: Sequence[str], timeout_s: float) -> list[str]:
        return [a for a in actors if a not in self.network.members]


@dataclass
class FakeDroneLink:
    """A vehicle that goes where it is told, and remembers every command."""

    calls: list[tuple[Any, ...]] = field(default_factory=list)
    fail_on: str = ""
    """A command name ("grab", "release", "goto") that fails with LinkError."""
    held: bool = False

    def holding(self) -> bool:
        self.calls.append(("holding",))
        return self.held

    def goto(self, position_m: m.Vec3, speed_m_s: float) -> m.Vec3:
        self._do("goto", position_m, speed_m_s)
        return position_m

    def grab(self) -> None:
        self._do("grab")
        self.held = True

    def release(self) -> None:
        self._do("release")
        self.held = False

    def _do(self, name: str, *args: Any) -> None:
        from llmdrone.actors.drone import LinkError

        self.calls.append((name, *args))
        if name == self.fail_on:
            raise LinkError(f"{name} failed: the fake was told to fail")
