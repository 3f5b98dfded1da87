"""A UDP relay between a drone and the sim's Crazyflie, for tests that break the link between
them as a radio link breaks."""

from __future__ import annotations

import socket
import threading

HOST = "127.0.0.1"


class Radio:
    """Relays CRTP datagrams between the drone (on ``port``) and the sim's Crazyflie. ``cut``
    drops them both ways, as when the drone flies out of range or the dongle is pulled; ``deaf``
    drops only the vehicle's answers, so that what the drone sends still reaches the vehicle, as
    when the acks are lost."""

    def __init__(self, sim_port: int) -> None:
        self.sim = (HOST, sim_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.upstream.settimeout(0.05)
        self.client: tuple[str, int] | None = None
        self.cut = threading.Event()
        self.deaf = threading.Event()
        self.stopping = threading.Event()
        self.threads = [threading.Thread(target=f, daemon=True) for f in (self._up, self._down)]
        for t in self.threads:
            t.start()

    def __enter__(self) -> Radio:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _up(self) -> None:
        while not self.stopping.is_set():
            try:
                data, self.client = self.sock.recvfrom(64)
            except TimeoutError:
                continue
            if not self.cut.is_set():
                self.upstream.sendto(data, self.sim)

    def _down(self) -> None:
        while not self.stopping.is_set():
            try:
                data = self.upstream.recv(64)
            except (TimeoutError, ConnectionRefusedError):
                continue
            if not (self.cut.is_set() or self.deaf.is_set()) and self.client is not None:
                self.sock.sendto(data, self.client)

    def close(self) -> None:
        self.stopping.set()
        for t in self.threads:
            t.join(2)
        self.sock.close()
        self.upstream.close()
