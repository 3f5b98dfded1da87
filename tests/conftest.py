"""Helpers for tests that use real Zenoh sessions on loopback and real actor processes."""

from __future__ import annotations

import os
import shutil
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
from typing import Any

import pytest
import zenoh

from llmdrone.actors.runtime import Actor, zenoh_config
from llmdrone.recorder.mcapfile import read_messages
from llmdrone.recorder.recover import recover
from llmdrone.schemas.messages import Message
from tests import leftovers

# Journals and flight records of the actors that tests start go to a folder of this run, never
# the user's own state; every test uses a site of its own within it.
RUN_STATE_DIR: Path | None = None
if "LLMDRONE_STATE_DIR" not in os.environ:
    RUN_STATE_DIR = Path(tempfile.mkdtemp(prefix="llmdrone-test-state-"))
    os.environ["LLMDRONE_STATE_DIR"] = str(RUN_STATE_DIR)

# Temporary files of the code under test, in this process and the processes it starts, go to a
# folder of this run, so that the leftovers check sees this run's and never another's. pytest's
# own (tmp_path) stay where they would be.
os.environ.setdefault("PYTEST_DEBUG_TEMPROOT", tempfile.gettempdir())
RUN_TMP_DIR = Path(tempfile.mkdtemp(prefix="llmdrone-test-tmp-"))
os.environ["TMPDIR"] = str(RUN_TMP_DIR)
tempfile.tempdir = str(RUN_TMP_DIR)


@pytest.hookimpl(trylast=True)  # after pytest's own, which tears down what -x left set up
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """The run's folders go with the run; a state folder the user named stays."""
    shutil.rmtree(RUN_TMP_DIR, ignore_errors=True)
    if RUN_STATE_DIR is not None:
        shutil.rmtree(RUN_STATE_DIR, ignore_errors=True)


LEFTOVERS_GRACE_S = 20.0
"""How long a test's processes, sockets, namespaces and temporary files may take to go once it
has ended."""


def _leaves_nothing(request: pytest.FixtureRequest) -> Iterator[None]:
    before = leftovers.snapshot()
    yield
    left = leftovers.left_behind(before, LEFTOVERS_GRACE_S)
    if not left.empty():
        leftovers.clean_up(left)
        pytest.fail(f"{request.node.nodeid} left these behind:\n{leftovers.describe(left)}", pytrace=False)


@pytest.fixture(autouse=True)
def leaves_nothing_behind(request: pytest.FixtureRequest) -> Iterator[None]:
    """A multi-process test stops every process it started, closes every port its processes
    listen on, and removes the network namespaces and temporary files it made, or it fails."""
    if request.node.get_closest_marker("integration") is None:
        yield
    else:
        yield from _leaves_nothing(request)


@pytest.fixture(autouse=True, scope="module")
def module_leaves_nothing_behind(request: pytest.FixtureRequest) -> Iterator[None]:
    """The same for what a module's fixtures start for all of its tests."""
    yield from _leaves_nothing(request)


def log_tails(log_dir: Path, chars: int = 3000) -> str:
    """The end of every actor log under a folder, for a failed assertion's message."""
    return "\n".join(f"--- {p}\n{p.read_text()[-chars:]}" for p in sorted(log_dir.rglob("*.log")))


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


ROUTE_TIMEOUT_S = 30.0
"""A bound on how long a declaration takes to cross the router: seconds on a busy 2-core machine."""


def _wait_matching(entity: Any, what: str, timeout_s: float) -> None:
    try:
        # zenoh's stub calls matching_status a bool; it is a MatchingStatus, whose truth is always True
        matched = wait_until(lambda: entity.matching_status.matching, timeout_s)
    finally:
        entity.undeclare()
    assert matched, f"{what} in {timeout_s:g} s"


def wait_heard(publisher: Actor, key: str, timeout_s: float = ROUTE_TIMEOUT_S) -> None:
    """Wait until the publisher's session knows of a subscriber of key, so that what it
    publishes from now on reaches one. A subscription reaches the other sessions some time after
    it is declared, through the router, and what is published before then is lost."""
    probe = publisher.session.declare_publisher(key)
    _wait_matching(probe, f"no subscriber of {key} reached {publisher.name}'s session", timeout_s)


def wait_routed(endpoint: str, key: str, timeout_s: float = ROUTE_TIMEOUT_S) -> None:
    """Wait until the router at endpoint knows of a subscriber of key (a fresh client's publisher
    matches once the router has told it). A client sends what it publishes to its router, which
    routes it on, so that what a process started from then on publishes is heard."""
    with zenoh.open(zenoh_config(connect=[endpoint])) as session:
        _wait_matching(
            session.declare_publisher(key), f"no subscriber of {key} reached {endpoint}", timeout_s
        )


def wait_served(client: Actor, key: str, timeout_s: float = ROUTE_TIMEOUT_S) -> None:
    """Wait until the client's session knows of a queryable of key, so that a query reaches it."""
    querier = client.session.declare_querier(key)
    _wait_matching(querier, f"no queryable of {key} reached {client.name}'s session", timeout_s)


def recorded_so_far(path: Path, scratch: Path) -> list[Message]:
    """What a running recorder has written: it closes a chunk every half second, and recover()
    reads every complete one of a file not yet finished."""
    if not path.exists():
        return []
    copy = scratch / f"so-far-{path.name}"
    recover(path, copy)
    return [msg for _, msg, _ in read_messages(copy)]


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
