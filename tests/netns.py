"""Hosts of our own for multi-host tests: Linux network namespaces joined by veth pairs to a
bridge that lives in a namespace of its own, so that nothing touches the machine's own network.
Addresses are in 10.231.0.0/24, which exists only inside these namespaces. Everything is removed
on exit, processes first."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path
from typing import IO

import pytest

SUBNET = "10.231.0"
NAMESPACE_PREFIX = f"ld{os.getpid()}-"
"""Every namespace this test run makes starts so, and no other run's does: what a run checks
for and removes is its own, even with another run on the same machine."""


def available() -> str:
    """Why namespaces cannot be made here, or "" when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"ldprobe{uuid.uuid4().hex[:4]}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"cannot make a network namespace: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


def needs_netns() -> None:
    reason = available()
    if reason:
        pytest.skip(reason)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


class Hosts:
    """Named hosts, each a namespace with one address on a shared bridge."""

    def __init__(self, names: list[str], log_dir: Path) -> None:
        self.tag = uuid.uuid4().hex[:4]
        self.names = names
        self.switch = f"{NAMESPACE_PREFIX}{self.tag}sw"
        self.ns = {name: f"{NAMESPACE_PREFIX}{self.tag}h{i}" for i, name in enumerate(names)}
        self.address = {name: f"{SUBNET}.{i + 1}" for i, name in enumerate(names)}
        self.log_dir = log_dir
        self.processes: list[tuple[subprocess.Popen[bytes], IO[bytes]]] = []

    def __enter__(self) -> Hosts:
        try:
            _ip("netns", "add", self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            for i, name in enumerate(self.names):
                ns, inside, outside = self.ns[name], f"ld{self.tag}v{i}", f"ld{self.tag}s{i}"
                _ip("netns", "add", ns)
                _ip("link", "add", inside, "netns", ns, "type", "veth", "peer", outside, "netns", self.switch)
                _ip("-n", ns, "addr", "add", f"{self.address[name]}/24", "dev", inside)
                _ip("-n", ns, "link", "set", inside, "up")
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", self.switch, "link", "set", outside, "master", "br0")
                _ip("-n", self.switch, "link", "set", outside, "up")
        except subprocess.CalledProcessError:
            self.__exit__()
            raise
        return self

    def start(self, host: str, name: str, *args: str) -> subprocess.Popen[bytes]:
        """`llmdrone ARGS` on a host, its output in log_dir/<name>.log."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = (self.log_dir / f"{name}.log").open("wb")
        command = ["ip", "netns", "exec", self.ns[host], sys.executable, "-m", "llmdrone", *args]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
        self.processes.append((process, log))
        return process

    def run(self, host: str, *command: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        """A command on a host, to the end; `python` means this interpreter."""
        argv = [sys.executable if c == "python" else c for c in command]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        return subprocess.run(
            ["ip", "netns", "exec", self.ns[host], *argv],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )

    def cut(self, host: str) -> None:
        """Unplug a host's cable."""
        _ip("-n", self.switch, "link", "set", f"ld{self.tag}s{self.names.index(host)}", "down")

    def mend(self, host: str) -> None:
        _ip("-n", self.switch, "link", "set", f"ld{self.tag}s{self.names.index(host)}", "up")

    def stop(self, process: subprocess.Popen[bytes], timeout: float = 30) -> int:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        return process.returncode

    def __exit__(self, *exc: object) -> None:
        for process, log in reversed(self.processes):
            self.stop(process)
            log.close()
        for ns in [*self.ns.values(), self.switch]:
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(pid), signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
