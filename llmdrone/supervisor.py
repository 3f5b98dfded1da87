"""`llmdrone up`: run the actors of one host as separate processes around a local Zenoh router.

An actor that dies is reported and restarted, up to a bound. Stopping sends SIGTERM to every
actor, the recorder last so that it keeps everything the others said, then SIGKILL to any actor
still running after a grace period.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import zenoh

from llmdrone.actors import registry
from llmdrone.actors.health import supervised_env
from llmdrone.actors.runtime import SUPERVISED_ENV, deploy_config_path, zenoh_config
from llmdrone.base.net import is_loopback
from llmdrone.deployment import ActorSpec
from llmdrone.schemas.actors import kind_of

STOP_GRACE_S = 10.0
RESTART_WINDOW_S = 60.0


@dataclass
class _Child:
    spec: ActorSpec
    process: subprocess.Popen[bytes]
    started: float
    restarts: int = 0
    """Restarts in a row, each within RESTART_WINDOW_S of the last: what max_restarts bounds."""
    restarted: int = 0
    """Restarts since `up` began, which the actor reports to `llmdrone status`."""
    log: IO[bytes] | None = None


def local_endpoint(listen: str) -> str:
    """The endpoint a process on this host uses to reach a router listening on ``listen``."""
    proto, _, address = listen.partition("/")
    host, _, port = address.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def local_router(listen: str) -> zenoh.Config:
    """The router of a one-host run without a deployment file."""
    return zenoh_config(deploy_config_path("router-local.json5"), listen=[listen], mode="router")


def security_note(listen: str, secured: bool) -> str:
    """What the log says about who can reach this router."""
    if secured:
        return "mutual TLS and access control on"
    if is_loopback(listen.partition("/")[2].rpartition(":")[0]):
        return "open (no TLS or access control): loopback only"
    return (
        "OPEN TO THE NETWORK: no TLS or access control, so anyone who reaches this router can "
        'command the drone. Across hosts, use a deployment file with security = "tls"'
    )


class Supervisor:
    def __init__(
        self,
        specs: list[ActorSpec],
        *,
        listen: str,
        site: str,
        router: zenoh.Config | None = None,
        connect: str | None = None,
        secured: bool = False,
        max_restarts: int = 3,
        log_dir: Path | None = None,
        verbose: bool = False,
    ) -> None:
        self.specs = specs
        self.listen = listen
        self.router_config = router if router is not None else local_router(listen)
        self.connect = connect if connect is not None else local_endpoint(listen)
        """Where actors connect, unless their own options name a config."""
        self.secured = secured
        self.site = site
        self.max_restarts = max_restarts
        self.log_dir = log_dir
        self.verbose = verbose
        self.children: dict[str, _Child] = {}
        self.failed: list[str] = []
        self._router: zenoh.Session | None = None
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name="supervisor", daemon=True)

    def start(self) -> None:
        try:
            self._router = zenoh.open(self.router_config)
        except zenoh.ZError as exc:
            raise SystemExit(
                f"up: cannot listen on {self.listen} ({exc}). Is another `llmdrone up` or zenohd "
                "running? Pick another endpoint with --listen-router."
            ) from None
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        for spec in self.specs:
            self.children[spec.name] = self._spawn(spec, restarts=0, restarted=0)
        names = ", ".join(s.name for s in self.specs) or "no actors"
        self.report(f"started {names} (router on {self.listen}; {security_note(self.listen, self.secured)})")
        self._watcher.start()

    def _watch(self) -> None:
        while not self._stopping.wait(0.2):
            with self._lock:
                self.poll()

    def _spawn(self, spec: ActorSpec, restarts: int, restarted: int) -> _Child:
        command = [
            sys.executable,
            "-m",
            "llmdrone",
            "actor",
            kind_of(spec.name),  # an instance's own name comes in its --instance
            *([] if "--config" in spec.args else ["--connect", self.connect]),
            "--site",
            self.site,
            *(["-v"] if self.verbose else []),
            *spec.args,
        ]
        log = None
        if self.log_dir:
            log = (self.log_dir / f"{spec.name}.log").open("ab")
        process = subprocess.Popen(
            command,
            stdout=log,
            stderr=subprocess.STDOUT if log else None,
            env={
                **os.environ,
                "PYTHONUNBUFFERED": "1",
                SUPERVISED_ENV: "1",
                **supervised_env(spec.host, restarted),
            },
        )
        return _Child(spec, process, time.monotonic(), restarts, restarted, log)

    def poll(self) -> None:
        """Report and restart actors that died."""
        for name, child in list(self.children.items()):
            code = child.process.poll()
            if code is None:
                continue
            if child.log:
                child.log.close()
            if time.monotonic() - child.started > RESTART_WINDOW_S:
                child.restarts = 0
            if child.restarts >= self.max_restarts:
                self.report(f"{name} exited with code {code}; gave up after {child.restarts} restarts")
                del self.children[name]
                self.failed.append(name)
                continue
            self.report(
                f"{name} exited with code {code}; restarting ({child.restarts + 1}/{self.max_restarts})"
            )
            self.children[name] = self._spawn(child.spec, child.restarts + 1, child.restarted + 1)

    def stop(self) -> None:
        self._stopping.set()
        if self._watcher.is_alive():
            self._watcher.join()
        children = list(self.children.values())
        # The drone first, so that it lands while the sim still flies its vehicle; the recorder
        # last, so that it writes down how everything else stopped.
        for first in ({"drone"}, set(registry.NAMES) - {"drone", "recorder"}, {"recorder"}):
            self._terminate([c for c in children if kind_of(c.spec.name) in first])
        self.children.clear()
        if self._router is not None:
            self._router.close()
            self._router = None
        self.report("all actors stopped")

    def _terminate(self, children: list[_Child]) -> None:
        for child in children:
            if child.process.poll() is None:
                child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in children:
            try:
                child.process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.report(f"{child.spec.name} did not stop in {STOP_GRACE_S:g} s; killing it")
                child.process.kill()
                child.process.wait()
            if child.log:
                child.log.close()

    def run_until_stopped(self) -> int:
        stop = False

        def on_signal(*_: object) -> None:
            nonlocal stop
            stop = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        while not stop and self.children:
            time.sleep(0.2)
        self.stop()
        return 1 if self.failed else 0

    def report(self, text: str) -> None:
        print(f"up: {text}", file=sys.stderr, flush=True)
