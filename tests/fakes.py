"""In-memory stand-ins for the bus and the vehicle, so that actor logic runs in milliseconds.

FakeBus meets the same Bus protocol as runtime.Actor. Several FakeBus instances on one FakeNetwork
reach each other: a publish calls every matching subscriber at once, a query calls the server's
handler at once. Every message still goes through the real codec both ways, so a message that
would not survive the wire does not survive here either.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from llmdrone.actors.drone.link import LinkError
from llmdrone.actors.drone.link import VehicleState as DroneLinkState
from llmdrone.actors.runtime import QueryError
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout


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
            raise QueryError(
                f"no {topic.actor} actor is running on site {self.site!r} (a fake: no wait)",
                m.Failure.UNREACHABLE,
            )
        _, handler = served
        try:
            reply = handler(codec.decode(codec.encode(request), topic.message))
        except Exception as exc:
            raise QueryError(
                f"{key} answered with an error: {topic.actor} failed: {exc}", m.Failure.REFUSED
            ) from exc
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
    """A vehicle that goes where it is told and remembers every command. Its magnet is passive,
    like the sim's: a block hangs under it after it comes down on a supply slot, and comes off
    when it comes down on the pad. It needs more thrust to hover while it holds one."""

    layout: PadLayout = field(default_factory=PadLayout)
    calls: list[tuple[Any, ...]] = field(default_factory=list)
    fail_on: str = ""
    """A command name ("connect", "takeoff", "go_to", "land") that fails with LinkError."""
    held: bool = False
    flying: bool = False
    battery_v: float = 4.1
    battery_low: bool = False
    misses: int = 0
    """How many catches the magnet misses before one holds."""
    uri: str = "fake://"
    rest_m: float = 0.03
    """Where its reference point sits above the floor when it has landed."""
    position_m: m.Vec3 = (-0.16, 0.095, 0.03)
    params: dict[str, float] = field(
        default_factory=lambda: {"posCtlPid.thrustBase": 36000.0, "ctrlMel.mass": 0.0297}
    )
    fence: Any = lambda point: True
    across_m: float = 0.0
    """How far across (in x) from every point it is sent to it settles: wind, a poor estimate."""
    across_over_pad_m: float = 0.0
    """How much further across it settles from points over the pad's grid: a gust there."""
    flying_lag: bool = False
    """As the firmware's flag: still "flying" after a landing (for 2 s, there)."""
    fault: Exception | None = None
    fault_at_go_to: int = 0
    """Raise fault at this go_to (counting from 1), as a flight check does; 0 never."""
    _go_tos: int = 0
    _connected: bool = False

    def connect(self) -> None:
        self._do("connect")
        self._connected = True

    def connected(self) -> bool:
        return self._connected

    def arm(self) -> None:
        self._do("arm")

    def takeoff(self, height_m: float, duration_s: float) -> None:
        self._do("takeoff", height_m)
        self.flying = True
        self.position_m = (self.position_m[0], self.position_m[1], height_m)

    def go_to(
        self, point_m: m.Vec3, duration_s: float, tolerance_m: float, settle_s: float, yaw_deg: float = 0.0
    ) -> m.Vec3:
        self._do("go_to", point_m, yaw_deg)
        self._go_tos += 1
        if self.fault is not None and self._go_tos == self.fault_at_go_to:
            raise self.fault
        over_pad = self.layout.cell_at(point_m[0], point_m[1]) is not None
        across = self.across_m + (self.across_over_pad_m if over_pad else 0.0)
        self.position_m = (point_m[0] + across, point_m[1], point_m[2])
        self._magnet(self.position_m)
        return self.position_m

    def hover(self, seconds: float) -> None:
        self._do("hover", seconds)

    def land(self, duration_s: float, height_m: float = 0.0) -> None:
        self._do("land")
        self.flying = self.flying_lag
        self.position_m = (self.position_m[0], self.position_m[1], self.rest_m)

    def state(self) -> DroneLinkState:
        return DroneLinkState(
            position_m=self.position_m,
            battery_v=self.battery_v,
            battery_low=self.battery_low,
            flying=self.flying,
            can_fly=True,
        )

    def mean_thrust(self, window_s: float) -> float:
        return 36000.0 * (1 + self.layout.block_kg / 0.0297 if self.held else 1.0)

    def set_param(self, name: str, value: float) -> None:
        self._do("set_param", name, value)
        self.params[name] = value

    def get_param(self, name: str) -> float:
        return self.params[name]

    def emergency_stop(self) -> None:
        self._do("emergency_stop")
        self.flying = False

    def reboot(self) -> None:
        self._do("reboot")

    def close(self) -> None:
        self._connected = False

    def _magnet(self, point: m.Vec3) -> None:
        layout = self.layout
        magnet_z = point[2] - self.rest_m - layout.tether_m
        x, y, _ = point
        slots = [layout.supply_slot_m(i) for i in range(layout.supply_slots)]
        at_slot = any(abs(x - sx) < 0.003 and abs(y - sy) < 0.003 for sx, sy, _ in slots)
        if not self.held and at_slot and magnet_z - layout.block_m < 0.006:
            if self.misses:
                self.misses -= 1
            else:
                self.held = True
        elif self.held and not at_slot and magnet_z - layout.block_m < 0.003:
            self.held = False

    def _do(self, name: str, *args: Any) -> None:
        self.calls.append((name, *args))
        if name == self.fail_on:
            raise LinkError(f"{name} failed: the fake was told to fail")


def judged_scene(pad: Mapping[m.Cell, int], request: m.SceneRequest) -> m.SceneState:
    """Vision's answer for a pad of known blocks per cell: every cell where the request's
    expectation differs from it, as vision names them."""
    doubts = None
    if request.expect is not None:
        expected = {c.cell: c.height for c in request.expect}
        doubts = [
            m.CellDoubt(cell=cell, believed=expected.get(cell, 0), seen=pad.get(cell, 0), why="judged")
            for cell in sorted({*expected, *pad})
            if expected.get(cell, 0) != pad.get(cell, 0)
        ]
    return m.SceneState(stamp_ns=request.stamp_ns, pad_found=True, cells=sorted(pad), doubts=doubts)
