"""A TCP relay on loopback that holds back every byte it forwards, for tests that must hold up
on a busy machine, where a Zenoh declaration or sample takes a second to cross the router. A
test that sleeps a fixed time for a subscription to arrive, or closes a session before what was
published has arrived, fails through it every time."""

from __future__ import annotations

import contextlib
import queue
import socket
import threading
import time

HOST = "127.0.0.1"
Held = queue.SimpleQueue[tuple[float, bytes]]
"""Bytes waiting to be forwarded, each with the time it is due."""


class SlowLink:
    """Listens on a free loopback port and relays each connection to ``target`` (a Zenoh
    ``tcp/HOST:PORT`` endpoint); bytes towards the target wait ``up_s``, bytes back ``down_s``.
    ``endpoint`` is what a session connects to instead of the target."""

    def __init__(self, target: str, *, up_s: float = 0.0, down_s: float = 0.0) -> None:
        host, port = target.removeprefix("tcp/").rsplit(":", 1)
        self.target = (host, int(port))
        self.delays = (up_s, down_s)
        self.listener = socket.socket()
        self.listener.bind((HOST, 0))
        self.listener.listen()
        self.listener.settimeout(0.1)
        self.endpoint = f"tcp/{HOST}:{self.listener.getsockname()[1]}"
        self.stopping = threading.Event()
        self.sockets: list[socket.socket] = []
        self.threads = [threading.Thread(target=self._accept, daemon=True)]
        self.threads[0].start()

    def __enter__(self) -> SlowLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _accept(self) -> None:
        while not self.stopping.is_set():
            try:
                near, _ = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            far = socket.create_connection(self.target)
            self.sockets += [near, far]
            for source, sink, delay in ((near, far, self.delays[0]), (far, near, self.delays[1])):
                held: Held = queue.SimpleQueue()
                for work, args in ((self._read, (source, held, delay)), (self._write, (held, sink))):
                    thread = threading.Thread(target=work, args=args, daemon=True)
                    thread.start()
                    self.threads.append(thread)

    def _read(self, source: socket.socket, held: Held, delay: float) -> None:
        with contextlib.suppress(OSError):
            while data := source.recv(65536):
                held.put((time.monotonic() + delay, data))
        held.put((0.0, b""))

    def _write(self, held: Held, sink: socket.socket) -> None:
        while not self.stopping.is_set():
            try:
                due, data = held.get(timeout=0.1)
            except queue.Empty:
                continue
            if not data or self.stopping.wait(max(0.0, due - time.monotonic())):
                break
            try:
                sink.sendall(data)
            except OSError:
                break
        with contextlib.suppress(OSError):
            sink.shutdown(socket.SHUT_WR)

    def close(self) -> None:
        self.stopping.set()
        self.listener.close()
        for s in self.sockets:
            s.close()
        for thread in self.threads:
            thread.join(timeout=2.0)
