"""CRTP over UDP, the link that cflib's ``udp://`` driver speaks (cflib 0.1.32 and later).

Each datagram holds one packet: a header byte, ``port << 4 | 0b1100 | channel`` (the two middle
bits are set for the bootloader's sake, as cflib's crtpstack does), then up to 30 bytes of data.
There is no framing, no checksum and no resending over UDP, so a peer answers every request it
gets. cflib scans the ports 19850 to 19859 by sending a null packet (0xFF) and waiting 0.1 s for
any answer.
"""

from __future__ import annotations

import heapq
import itertools
import random
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

MAX_DATA = 30
FIRST_PORT = 19850
"""The first UDP port that cflib scans; a site's drones take the ports from here up."""


class Port(IntEnum):
    CONSOLE = 0x0
    PARAM = 0x2
    COMMANDER = 0x3
    MEM = 0x4
    LOG = 0x5
    LOCALIZATION = 0x6
    GENERIC_SETPOINT = 0x7
    HIGH_LEVEL = 0x8
    SUPERVISOR = 0x9
    PLATFORM = 0xD
    LINK = 0xF


@dataclass(frozen=True)
class Packet:
    port: int
    channel: int
    data: bytes = b""

    @classmethod
    def parse(cls, datagram: bytes) -> Packet | None:
        if not datagram or len(datagram) > MAX_DATA + 1:
            return None
        header = datagram[0]
        return cls(header >> 4, header & 0x3, bytes(datagram[1:]))

    @property
    def is_null(self) -> bool:
        """The link's keep-alive and scan probe: port 15, channel 3."""
        return self.port == Port.LINK and self.channel == 3

    def encode(self) -> bytes:
        if len(self.data) > MAX_DATA:
            raise ValueError(f"a CRTP packet carries at most {MAX_DATA} bytes, not {len(self.data)}")
        return bytes(((self.port & 0xF) << 4 | 0b1100 | (self.channel & 0x3),)) + self.data


@dataclass(frozen=True)
class LinkModel:
    """How the radio between the computer and a Crazyflie delays packets.

    A Crazyradio resends a packet until the Crazyflie acknowledges it (its auto-retry), and the
    Crazyflie's answers ride on those acknowledgements; so a link that loses packets delays them
    rather than dropping them. The numbers are our estimates: a round trip of about 6 ms and some
    500 packets a second each way, with which a first connect (a stock firmware's tables, one
    entry a round trip, then every param's value) takes several seconds, as one over a
    Crazyradio does."""

    latency_s: float = 0.0
    """One way."""
    packets_per_s: float = 0.0
    """Each way; 0 for no limit."""
    loss: float = 0.0
    """The share of tries the radio loses, each resent retry_s later."""
    retry_s: float = 0.0005


LINKS = {
    "ideal": LinkModel(),
    "radio": LinkModel(latency_s=0.003, packets_per_s=500.0),
    "lossy": LinkModel(latency_s=0.003, packets_per_s=500.0, loss=0.2),
}
"""`sim --link`: none of a radio's delays, a good radio link, or one that loses a fifth of tries."""
DEFAULT_LINK = "ideal"


class _Delays:
    """When each packet gets through one way of a link: after the latency, no sooner than the
    link's rate allows after the one before, and later for every try the radio lost."""

    def __init__(self, model: LinkModel, rng: random.Random) -> None:
        self.model, self.rng = model, rng
        self._free_at = 0.0

    def due(self, now: float) -> float:
        m = self.model
        at = now + m.latency_s
        while m.loss and self.rng.random() < m.loss:
            at += m.retry_s
        if m.packets_per_s:
            at = max(at, self._free_at)
            self._free_at = at + 1 / m.packets_per_s
        return at


Handler = Callable[[Packet], list[Packet]]
Tick = Callable[[float], list[Packet]]
Bootloader = Callable[[int, bytes], bool]
BOOTLOADER_MARK = 0xFE
"""A null packet whose data starts so carries a command for the radio chip's bootloader."""


class UdpLink:
    """Serves one simulated Crazyflie on one UDP port, on a thread of its own.

    Replies go to whoever sent the request. Streamed packets (log blocks) go to the last client
    that spoke, as a real Crazyflie has one radio link at a time. ``tick`` runs every
    ``tick_s`` at least, with the monotonic time, and returns what to stream.
    """

    def __init__(
        self,
        host: str,
        port: int,
        handle: Handler,
        tick: Tick,
        on_air: Callable[[], bool] = lambda: True,
        bootloader: Bootloader = lambda command, args: False,
        tick_s: float = 0.002,
        link: LinkModel = LINKS[DEFAULT_LINK],
        seed: int = 0,
    ) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot serve a simulated Crazyflie on udp://{host}:{port}: {exc}") from exc
        self._sock.settimeout(tick_s)
        self.address = self._sock.getsockname()
        self._handle = handle
        self._tick = tick
        self._on_air = on_air
        self._bootloader = bootloader
        self._peer: tuple[str, int] | None = None
        self._tick_s = tick_s
        rng = random.Random(seed)
        self._delays_in, self._delays_out = _Delays(link, rng), _Delays(link, rng)
        self._delayed = link != LinkModel()
        self._queue: list[tuple[float, int, bool, Packet, tuple[str, int]]] = []
        """Packets on their way: when due, in order, inbound or not, the packet, its peer."""
        self._order = itertools.count()
        self._stopping = threading.Event()
        self.packets_in = 0
        self._thread = threading.Thread(target=self._run, name=f"crtp-{port}", daemon=True)

    @property
    def uri(self) -> str:
        return f"udp://{self.address[0]}:{self.address[1]}"

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stopping.set()
        self._thread.join(timeout=2)
        self._sock.close()

    def _run(self) -> None:
        while not self._stopping.is_set():
            wait = self._queue[0][0] - time.monotonic() if self._queue else self._tick_s
            self._sock.settimeout(min(max(wait, 0.0001), self._tick_s))
            try:
                datagram, sender = self._sock.recvfrom(64)
            except TimeoutError:
                datagram, sender = b"", None
            except OSError:
                if self._stopping.is_set():
                    return
                continue
            if sender is not None:
                self._arrive(datagram, sender)
            self._deliver_due()
            if self._peer is not None:
                for packet in self._tick(time.monotonic()):
                    self._send(packet, self._peer)

    def _arrive(self, datagram: bytes, sender: tuple[str, int]) -> None:
        packet = Packet.parse(datagram)
        if packet is None:
            return
        self.packets_in += 1
        if not self._delayed:
            self._receive(packet, sender)
            return
        due = self._delays_in.due(time.monotonic())
        heapq.heappush(self._queue, (due, next(self._order), True, packet, sender))

    def _deliver_due(self) -> None:
        now = time.monotonic()
        while self._queue and self._queue[0][0] <= now:
            _, _, inbound, packet, peer = heapq.heappop(self._queue)
            if inbound:
                self._receive(packet, peer)
            else:
                self._transmit(packet, peer)

    def _receive(self, packet: Packet, sender: tuple[str, int]) -> None:
        if packet.is_null and packet.data[:1] == bytes((BOOTLOADER_MARK,)) and len(packet.data) >= 2:
            if self._bootloader(packet.data[1], packet.data[2:]):
                self._send(Packet(Port.LINK, 3), sender)  # the radio chip's ack
            return
        if not self._on_air():
            return  # booting, or powered off: nothing answers, not even the radio's ack
        if packet.is_null:
            # A scan probe or keep-alive: answer with an empty packet, as the radio's ack would.
            self._send(Packet(Port.LINK, 3), sender)
            return
        self._peer = sender
        for reply in self._handle(packet):
            self._send(reply, sender)

    def _send(self, packet: Packet, to: tuple[str, int]) -> None:
        if not self._delayed:
            self._transmit(packet, to)
            return
        due = self._delays_out.due(time.monotonic())
        heapq.heappush(self._queue, (due, next(self._order), False, packet, to))

    def _transmit(self, packet: Packet, to: tuple[str, int]) -> None:
        try:
            self._sock.sendto(packet.encode(), to)
        except OSError:
            # The client went away (ICMP port unreachable); it finds out from its own side.
            if to == self._peer:
                self._peer = None
