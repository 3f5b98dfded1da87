"""Helpers for tests that use real Zenoh sessions on loopback and real actor processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from llmdrone.actors.runtime import Actor, zenoh_config

# Journals and flight records of the actors that tests start go to a folder of this run, never
# the user's own state; every test uses a site of its own within it.
os.environ.setdefault("LLMDRONE_STATE_DIR", str(Path(tempfile.mkdtemp(prefix="llmdrone-test-state-"))))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


SIM_TEST_DEFAULTS = {"--preset": "ideal", "--profile": "fast", "--speed": "2"}
"""A sim deployment for tests: no random errors, the fast flight profile, twice real time."""


def sim_test_args(args: tuple[str, ...]) -> list[str]:
    """`up` options for a test: the defaults above unless given, and a free port for the sim's
    Crazyflie so that tests never meet another sim."""
    extra = [
        word for option, value in SIM_TEST_DEFAULTS.items() if option not in args for word in (option, value)
    ]
    if "--crtp-port" not in args:
        extra += ["--crtp-port", str(free_udp_port())]
    return [*args, *extra]


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@pytest.fixture
def site() -> str:
    return "t" + uuid.uuid4().hex[:8]


@pytest.fixture
def router() -> Iterator[str]:
    """A Zenoh router on a free loopback port; yields its endpoint."""
    endpoint = free_endpoint()
    session = zenoh.open(zenoh_config(mode="router", listen=[endpoint], connect=[]))
    yield endpoint
    session.close()


@contextmanager
def actor(name: str, endpoint: str, site: str) -> Iterator[Actor]:
    a = Actor(name, zenoh_config(connect=[endpoint]), site)
    try:
        yield a
    finally:
        a.close()


def llmdrone(
    *args: str, timeout: float = 120, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """The `llmdrone` command in a process of its own, as a user runs it; its output kept."""
    return subprocess.run(
        [sys.executable, "-m", "llmdrone", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def actor_pid(name: str, site: str) -> int | None:
    """The process of an actor of a site, as `up` started it; None when there is none."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode(errors="replace") for a in argv]
        if "actor" in words and name in words and site in words and words[words.index("actor") + 1] == name:
            return int(entry.name)
    return None


def wait_until(predicate: Callable[[], object], timeout_s: float = 10.0, every_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(every_s)
    return bool(predicate())


@contextmanager
def llmdrone_up(endpoint: str, site: str, log_dir: Path, *args: str) -> Iterator[subprocess.Popen[bytes]]:
    """`llmdrone up` in its own process, its own output in log_dir/up.log; stopped with SIGINT,
    as a user's Ctrl-C would."""
    command = [
        sys.executable,
        "-m",
        "llmdrone",
        "up",
        "--listen-router",
        endpoint,
        "--site",
        site,
        "--log-dir",
        str(log_dir),
        *sim_test_args(args),
    ]
    log_dir.mkdir(parents=True, exist_ok=True)
    output = (log_dir / "up.log").open("wb")
    process = subprocess.Popen(
        command, stdout=output, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    try:
        yield process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        output.close()
