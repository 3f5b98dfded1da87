"""Stock cflib drives the simulated Crazyflie over real UDP on 127.0.0.1, exactly as it drives a
sim through its ``udp://`` driver: TOCs and the TOC cache, params, log blocks, the supervisor, the
high-level commander, scanning, many drones at once, and garbage on the wire.

Most tests run the sim as its own process (``llmdrone actor sim``), as a deployment does. The TOC
cache test builds the sim in-process instead, so that it can count the TOC requests that reach
the firmware side.

cflib's own waits are unbounded over UDP (a SyncCrazyflie waits forever for an answer that never
comes), so the tests connect through the drone's bounded open (cflink.open_link), and every other
cflib call that waits runs under ``bounded``, which fails the test instead.
"""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from itertools import pairwise
from pathlib import Path
from typing import Any, TypeVar

import cflib.crtp
import numpy as np
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig

from llmdrone.actors.drone.cflink import MIN_THRUST_SAMPLES, CflibLink, open_link, stop_pings
from llmdrone.actors.drone.link import VehicleLocked
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.sim.crtp import FIRST_PORT, Packet, Port, UdpLink
from llmdrone.sim.models import DEFAULT_MODEL, MODELS
from tests.conftest import actor
from tests.radio import Radio

REST_M = MODELS[DEFAULT_MODEL].rest_height_m
"""Where a landed Crazyflie 2.1's deck, the estimate's reference point, sits above the floor."""

pytestmark = pytest.mark.integration

T = TypeVar("T")

HOST = "127.0.0.1"
SETTLE_TOLERANCE_M = 0.02
POSE = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stabilizer.thrust", "supervisor.info")
"""One log block of 22 bytes: where the drone believes it is, its thrust and the supervisor's bits."""
FLYING_BIT = 4


@pytest.fixture(scope="module", autouse=True)
def cflib_drivers() -> None:
    cflib.crtp.init_drivers()


# --- helpers ---------------------------------------------------------------------------------------


def bounded(timeout_s: float, what: str, call: Callable[[], T]) -> T:
    """call() on a thread of its own; the test fails if it has not returned within timeout_s."""
    result: list[T] = []
    error: list[BaseException] = []

    def run() -> None:
        try:
            result.append(call())
        except BaseException as exc:
            error.append(exc)

    thread = threading.Thread(target=run, name=f"bounded {what}", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        pytest.fail(f"{what} did not finish within {timeout_s} s")
    if error:
        raise error[0]
    return result[0]


def wait_for(predicate: Callable[[], bool], timeout_s: float, every_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(every_s)
    return predicate()


def free_udp_ports(count: int) -> int:
    """The first of `count` consecutive free UDP ports on 127.0.0.1, below the ephemeral range so
    that no client socket is handed one of them while the sim starts."""
    rng = random.Random()
    for _ in range(100):
        first = rng.randrange(20000, 32000 - count)
        sockets: list[socket.socket] = []
        try:
            for port in range(first, first + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sockets.append(s)
                s.bind((HOST, port))
        except OSError:
            continue
        finally:
            for s in sockets:
                s.close()
        return first
    raise RuntimeError(f"no {count} consecutive free UDP ports between 20000 and 32000")


def crtp_answers(port: int, timeout_s: float = 0.1) -> bool:
    """Whether something on udp://127.0.0.1:port answers a null packet, as cflib's scan asks."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        try:
            s.connect((HOST, port))
            s.send(b"\xff")
            return bool(s.recv(64))
        except OSError:  # a timeout, or refused: nothing listens yet
            return False


def udp_port_taken(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((HOST, port))
        except OSError:
            return True
    return False


def tail(path: Path, lines: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no output)"


@contextmanager
def sim_process(
    router: str, site: str, log: Path, first_port: int, drones: int = 1, speed: float = 1.0, *extra: str
) -> Iterator[subprocess.Popen[bytes]]:
    """`llmdrone actor sim` in its own process with no camera; yields once every drone's port
    answers a null packet. Terminated (SIGTERM, as a supervisor stops it) when the block ends."""
    command = [
        sys.executable,
        "-m",
        "llmdrone",
        "actor",
        "sim",
        "--site",
        site,
        "--connect",
        router,
        "--drones",
        str(drones),
        "--crtp-port",
        str(first_port),
        "--fps",
        "0",
        "--speed",
        str(speed),
        *extra,
    ]
    with log.open("wb") as output:
        process = subprocess.Popen(
            command, stdout=output, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"}
        )
        try:
            ports = range(first_port, first_port + drones)
            deadline = time.monotonic() + 30
            waiting = list(ports)
            while waiting and time.monotonic() < deadline and process.poll() is None:
                waiting = [p for p in waiting if not crtp_answers(p)]
                if waiting:
                    time.sleep(0.05)
            if waiting:
                pytest.fail(f"the sim never answered on UDP ports {waiting}:\n{tail(log)}")
            yield process
        finally:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(20)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait(10)


@contextmanager
def connected(uri: str, cache: Path, timeout_s: float = 10.0) -> Iterator[Crazyflie]:
    """Stock cflib, fully connected (TOCs and every param value) through the drone's own bounded
    open, with a TOC cache; its pings are stopped before it closes, as the drone's link does."""
    cf, why = open_link(uri, cache, timeout_s, timeout_s)
    if cf is None:
        pytest.fail(f"cannot connect to {uri}: {why}")
    try:
        yield cf
    finally:
        stop_pings(cf)
        bounded(timeout_s, f"closing {uri}", cf.close_link)


def connect_once(uri: str, cache: Path, cycle: int, timeout_s: float = 10.0) -> tuple[float, float]:
    """The drone's bounded open, then close_link; returns how long connecting took and how long
    closing took."""
    start = time.monotonic()
    cf, why = open_link(uri, cache, timeout_s, timeout_s)
    connected_at = time.monotonic()
    assert cf is not None, f"cycle {cycle} did not connect: {why}"
    stop_pings(cf)
    bounded(timeout_s, f"close_link in cycle {cycle}", cf.close_link)
    return connected_at - start, time.monotonic() - connected_at


class Stream:
    """A stock LogConfig's samples as they come: (firmware timestamp in ms, arrival, values)."""

    def __init__(self, cf: Crazyflie, names: tuple[str, ...], period_ms: int, name: str = "test") -> None:
        self.config = LogConfig(name=name, period_in_ms=period_ms)
        for n in names:
            self.config.add_variable(n)
        self.samples: list[tuple[int, float, dict[str, Any]]] = []
        self._lock = threading.Lock()
        self.config.data_received_cb.add_callback(self._on_data)
        cf.log.add_config(self.config)
        self.config.start()
        if not wait_for(lambda: bool(self.samples), 5.0):
            pytest.fail(f"log block {name} never streamed")

    def _on_data(self, stamp_ms: int, data: dict[str, Any], config: LogConfig) -> None:
        with self._lock:
            self.samples.append((stamp_ms, time.monotonic(), dict(data)))

    def latest(self) -> dict[str, Any]:
        with self._lock:
            return self.samples[-1][2]

    def since(self, t: float) -> list[dict[str, Any]]:
        with self._lock:
            return [values for _, at, values in self.samples if at >= t]

    def position(self) -> tuple[float, float, float]:
        v = self.latest()
        return (v["stateEstimate.x"], v["stateEstimate.y"], v["stateEstimate.z"])

    def settle(
        self,
        target: tuple[float, float, float],
        timeout_s: float,
        tolerance_m: float = SETTLE_TOLERANCE_M,
        hold_s: float = 0.3,
    ) -> float:
        """Wait until every streamed position of the last hold_s is within tolerance_m of target
        on each axis; returns the worst error of that window. Fails after timeout_s."""

        def error(values: dict[str, Any]) -> float:
            at = (values["stateEstimate.x"], values["stateEstimate.y"], values["stateEstimate.z"])
            return max(abs(a - b) for a, b in zip(at, target, strict=True))

        deadline = time.monotonic() + timeout_s
        while True:
            window = self.since(time.monotonic() - hold_s)
            if len(window) >= 3 and max(error(v) for v in window) <= tolerance_m:
                return max(error(v) for v in window)
            if time.monotonic() > deadline:
                pytest.fail(
                    f"the drone did not settle at {target} within {timeout_s} s: it is at {self.position()}"
                )
            time.sleep(0.02)


def in_step(s: socket.socket, tries: int = 200) -> None:
    """A null packet's round trip on a connected socket: once its answer comes, the sim has
    taken every datagram sent before it. Whatever else comes back on the way is dropped."""
    s.send(b"\xff")
    for _ in range(tries):
        if s.recv(64) == b"\xff":
            return
    pytest.fail(f"no answer to a null packet among {tries} datagrams")


def _log_index(name: str) -> int:
    """Where a variable sits in the simulated Crazyflie's log TOC, for packets made by hand."""
    from llmdrone.sim.crazyflie import Crazyflie as Firmware
    from llmdrone.sim.flight import Vehicle

    names = [v.full_name for v in Firmware(Vehicle(position_m=np.zeros(3))).log_toc.variables]
    return names.index(name)


def arm(cf: Crazyflie) -> None:
    """Arm, as a Crazyflie 2.1 Brushless needs before each take-off (a 2.1 has armed itself),
    and wait for the supervisor to say it can fly."""
    cf.supervisor.send_arming_request(True)
    assert wait_for(lambda: cf.supervisor.can_fly, 3.0), "the supervisor never said the drone can fly"


# --- the sim in-process, for counting what reaches it --------------------------------------------


class CountingSim:
    """World + Crazyflie firmware + UdpLink in this process, stepped in real time on a thread of
    its own as sim/engine.py's loop does; counts every TOC request that reaches the firmware."""

    def __init__(self) -> None:
        from llmdrone.schemas.pad import PadLayout
        from llmdrone.sim.crazyflie import Crazyflie as Firmware
        from llmdrone.sim.world import World

        self.world = World(PadLayout.load(None), drones=1)
        self.firmware = Firmware(self.world.drones[0].vehicle)
        self.toc_requests: Counter[tuple[str, int]] = Counter()
        """(port name, TOC command) -> how many: command 2 fetches an item, 3 the TOC's info."""
        self.link = UdpLink(HOST, 0, self._handle, self.firmware.tick)
        self._stop = threading.Event()
        self._stepper = threading.Thread(target=self._step, name="counting-sim", daemon=True)

    def _handle(self, packet: Packet) -> list[Packet]:
        if packet.port in (Port.LOG, Port.PARAM) and packet.channel == 0 and packet.data:
            self.toc_requests[(Port(packet.port).name, packet.data[0])] += 1
        return self.firmware.handle(packet)

    def _step(self) -> None:
        from llmdrone.sim.world import PHYSICS_HZ

        steps, start = 0, time.monotonic()
        while not self._stop.is_set():
            due = min(int((time.monotonic() - start) * PHYSICS_HZ) - steps, PHYSICS_HZ // 4)
            for _ in range(max(due, 0)):
                steps += 1
                self.world.step()
            time.sleep(0.001)

    def __enter__(self) -> CountingSim:
        self.link.start()
        self._stepper.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._stepper.join(5)
        self.link.stop()
        self.world.close()


# --- tests -----------------------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_tocs_and_a_param_round_trip(router, site, tmp_path):
    port = free_udp_ports(1)
    with (
        sim_process(router, site, tmp_path / "sim.log", port),
        connected(f"udp://{HOST}:{port}", tmp_path / "cache") as cf,
    ):
        log_toc, param_toc = cf.log.toc.toc, cf.param.toc.toc
        for name in (
            "stateEstimate.x",
            "stateEstimate.y",
            "stateEstimate.z",
            "stateEstimate.yaw",
            "pm.vbat",
            "pm.state",
            "lighthouse.status",
            "kalman.varPX",
            "kalman.varPY",
            "kalman.varPZ",
        ):
            group, var = name.split(".")
            assert var in log_toc.get(group, {}), f"{name} is not in the log TOC"
        assert log_toc["stateEstimate"]["x"].ctype == "float"
        assert log_toc["pm"]["state"].ctype == "int8_t"
        for name in ("deck.bcLighthouse4", "stabilizer.estimator", "kalman.resetEstimation"):
            group, var = name.split(".")
            assert var in param_toc.get(group, {}), f"{name} is not in the param TOC"

        assert cf.param.get_value("deck.bcLighthouse4") == "1"
        with pytest.raises(AttributeError, match="read-only"):
            cf.param.set_value("deck.bcLighthouse4", 0)  # the TOC marks it read-only

        # A write goes out on the write channel; the firmware echoes it, and cflib's update
        # callback sees the echo. A fresh read then asks the sim what it stored.
        updates: list[str] = []
        seen = threading.Event()

        def updated(name: str, value: str) -> None:
            updates.append(value)
            seen.set()

        cf.param.add_update_callback(group="stabilizer", name="estimator", cb=updated)
        before = cf.param.get_value("stabilizer.estimator")
        wanted = "1" if before != "1" else "2"
        cf.param.set_value("stabilizer.estimator", int(wanted))
        assert seen.wait(5), "no param update came back after the write"
        assert updates == [wanted] and cf.param.get_value("stabilizer.estimator") == wanted
        seen.clear()
        cf.param.request_param_update("stabilizer.estimator")
        assert seen.wait(5), "no answer to a param read"
        assert updates == [wanted, wanted]


@pytest.mark.timeout(60)
def test_log_block_at_100_hz(router, site, tmp_path):
    port = free_udp_ports(1)
    with (
        sim_process(router, site, tmp_path / "sim.log", port),
        connected(f"udp://{HOST}:{port}", tmp_path / "cache") as cf,
    ):
        names = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw", "pm.vbat")
        stream = Stream(cf, names, period_ms=10)
        start = time.monotonic()
        time.sleep(1.0)
        window = [(stamp, values) for stamp, at, values in list(stream.samples) if at >= start]
        elapsed = time.monotonic() - start
        stream.config.stop()
    rate = len(window) / elapsed
    print(f"log block at period 10 ms: {len(window)} samples in {elapsed:.2f} s, {rate:.0f}/s")
    assert 50 <= rate <= 130
    stamps = [stamp for stamp, _ in window]
    assert all(b >= a for a, b in pairwise(stamps)), "timestamps went backwards"
    assert stamps[-1] > stamps[0]
    # The firmware's clock runs with the wall clock: 1 s of samples spans about 1 s of stamps.
    assert 0.5 * elapsed * 1000 <= stamps[-1] - stamps[0] <= 1.5 * elapsed * 1000
    values = window[-1][1]
    assert 3.0 < values["pm.vbat"] < 4.3
    assert abs(values["stateEstimate.z"] - REST_M) < 0.01, "its deck height"


@pytest.mark.timeout(90)
def test_fly_takeoff_go_to_land_and_stop(router, site, tmp_path):
    port = free_udp_ports(1)
    with (
        sim_process(router, site, tmp_path / "sim.log", port),
        connected(f"udp://{HOST}:{port}", tmp_path / "cache") as cf,
    ):
        hl = cf.high_level_commander
        stream = Stream(cf, POSE, period_ms=20)
        x0, y0, z0 = stream.position()
        assert abs(z0 - REST_M) < 0.01, "a landed Crazyflie reads its deck's height"
        assert not cf.supervisor.is_flying
        arm(cf)

        hl.takeoff(0.3, 1.5)
        time.sleep(1.5)
        stream.settle((x0, y0, 0.3), timeout_s=4)
        assert cf.supervisor.is_flying

        target = (x0 + 0.2, y0 + 0.1, 0.4)
        hl.go_to(*target, 0.0, 2.0)
        time.sleep(2.0)
        stream.settle(target, timeout_s=4)

        dx, dy, dz = -0.1, 0.05, -0.15
        hl.go_to(dx, dy, dz, 0.0, 1.5, relative=True)
        target = (target[0] + dx, target[1] + dy, target[2] + dz)
        time.sleep(1.5)
        stream.settle(target, timeout_s=4)

        hl.land(REST_M, 1.5)
        time.sleep(1.5)
        stream.settle((target[0], target[1], REST_M), timeout_s=4)
        assert wait_for(lambda: not cf.supervisor.is_flying, 3), "the supervisor still says flying"
        assert wait_for(lambda: stream.latest()["stabilizer.thrust"] == 0, 2), "the motors run after landing"
        assert not stream.latest()["supervisor.info"] & (1 << FLYING_BIT)

        # The high-level stop turns the motors off wherever the drone is.
        hl.takeoff(0.2, 1.0)
        assert wait_for(lambda: stream.position()[2] > 0.15, 4), "the second take-off never climbed"
        hl.stop()
        assert wait_for(lambda: stream.latest()["stabilizer.thrust"] == 0, 1), "stop left the motors on"
        assert wait_for(lambda: stream.position()[2] < REST_M + 0.01, 2), (
            "the drone did not come down after stop"
        )
        assert wait_for(lambda: not cf.supervisor.is_flying, 2)


@pytest.mark.timeout(60)
def test_the_toc_cache_spares_every_toc_item(tmp_path):
    # In-process: the counting needs to see what reaches the firmware side.
    cache = tmp_path / "cache"
    with CountingSim() as sim:
        log_items, param_items = len(sim.firmware.log_toc.variables), len(sim.firmware.param_toc.variables)
        with connected(sim.link.uri, cache) as cf:
            first = dict(sim.toc_requests)
            log_names = {(g, n) for g, names in cf.log.toc.toc.items() for n in names}
        assert first == {("LOG", 3): 1, ("LOG", 2): log_items, ("PARAM", 3): 1, ("PARAM", 2): param_items}
        cached = {p.name for p in cache.glob("*.json")}
        assert cached == {f"{sim.firmware.log_toc.crc:08X}.json", f"{sim.firmware.param_toc.crc:08X}.json"}

        sim.toc_requests.clear()
        with connected(sim.link.uri, cache) as cf:
            second = dict(sim.toc_requests)
            assert {(g, n) for g, names in cf.log.toc.toc.items() for n in names} == log_names
            assert cf.param.get_value("deck.bcLighthouse4") == "1"
        assert second == {("LOG", 3): 1, ("PARAM", 3): 1}, "the second connect fetched TOC items"


@pytest.mark.timeout(300)
def test_a_hundred_connects_in_a_row(router, site, tmp_path):
    port = free_udp_ports(1)
    uri = f"udp://{HOST}:{port}"
    cache = tmp_path / "cache"
    opens_s: list[float] = []
    closes_s: list[float] = []
    with sim_process(router, site, tmp_path / "sim.log", port) as process:
        for cycle in range(100):
            open_s, close_s = connect_once(uri, cache, cycle)
            opens_s.append(open_s)
            closes_s.append(close_s)
            if cycle == 0:
                warm = {p.name: p.stat().st_mtime_ns for p in cache.glob("*.json")}
                assert len(warm) == 2
        assert process.poll() is None
    # cflib writes a cache file only after fetching a TOC item by item: none was rewritten.
    assert {p.name: p.stat().st_mtime_ns for p in cache.glob("*.json")} == warm
    # Closing takes most of a cycle, in cflib: close_link joins its packet handler thread with a
    # 1 s timeout, and that thread is often asleep in a 1 s receive_packet wait by then. With the
    # pings stopped first (stop_pings) nothing comes in either, so the driver's receive thread
    # waits out its 1 s socket timeout as well: about 2 s a cycle.
    cycles = [a + b for a, b in zip(opens_s, closes_s, strict=True)]
    for what, times in (
        ("cycle", cycles),
        ("open_link to fully connected", opens_s),
        ("close_link", closes_s),
    ):
        print(
            f"100 connects, {what}: median {statistics.median(times):.3f} s, max {max(times):.3f} s, "
            f"first {times[0]:.3f} s, total {sum(times):.1f} s"
        )


@pytest.mark.timeout(120)
def test_five_drones_fly_at_once(router, site, tmp_path):
    first_port, drones = free_udp_ports(5), 5
    errors: list[str] = []
    reached: dict[int, list[float]] = {}

    def fly(index: int) -> None:
        uri = f"udp://{HOST}:{first_port + index}"
        try:
            # A cache of its own: cflib creates a missing cache folder racily (exists, then makedirs).
            with connected(uri, tmp_path / f"cache{index}", timeout_s=20) as cf:
                hl = cf.high_level_commander
                stream = Stream(cf, POSE, period_ms=20, name=f"pose{index}")
                x0, y0, _ = stream.position()
                arm(cf)
                height = 0.2 + 0.05 * index
                hl.takeoff(height, 1.5)
                time.sleep(1.5)
                errs = [stream.settle((x0, y0, height), timeout_s=6)]
                target = (x0 + 0.1 + 0.02 * index, y0 - 0.05, height + 0.05)
                hl.go_to(*target, 0.0, 1.5)
                time.sleep(1.5)
                errs.append(stream.settle(target, timeout_s=6))
                hl.land(REST_M, 1.5)
                time.sleep(1.5)
                errs.append(stream.settle((target[0], target[1], REST_M), timeout_s=6))
                assert wait_for(lambda: not cf.supervisor.is_flying, 3)
                reached[index] = errs
        except BaseException as exc:  # pytest.fail raises a BaseException
            errors.append(f"drone {index} on {uri}: {exc!r}")

    with sim_process(router, site, tmp_path / "sim.log", first_port, drones) as process:
        pilots = [
            threading.Thread(target=fly, args=(i,), name=f"pilot{i}", daemon=True) for i in range(drones)
        ]
        for pilot in pilots:
            pilot.start()
        deadline = time.monotonic() + 90
        for pilot in pilots:
            pilot.join(max(0.0, deadline - time.monotonic()))
        assert not any(p.is_alive() for p in pilots), "a pilot thread is still flying after 90 s"
        assert process.poll() is None
    assert errors == []
    assert sorted(reached) == list(range(drones))
    print("worst settled error per drone (m):", {i: round(max(e), 4) for i, e in sorted(reached.items())})


@pytest.mark.timeout(60)
def test_the_drone_closes_its_link_once_cflibs_pings_have_stopped(router, site, tmp_path):
    # cflib pings every 0.1 s from a thread of its own. A ping sent on the socket being closed
    # fails, and the failure runs the disconnect callbacks on that thread, which join it: "cannot
    # join current thread", seen when five drones closed at once.
    port = free_udp_ports(1)
    with sim_process(router, site, tmp_path / "sim.log", port):
        link = CflibLink(f"udp://{HOST}:{port}", tmp_path / "cache", connect_timeout_s=20)
        bounded(30, "connecting the drone's link", link.connect)
        driver = link._cf.link
        close_driver = driver.close
        pinging_at_close: list[bool] = []

        def close_watched() -> None:
            pinging = [t for t in threading.enumerate() if t.name == "ping_thread" and t.is_alive()]
            pinging_at_close.append(bool(pinging))
            close_driver()

        driver.close = close_watched
        link.close()
    assert pinging_at_close and not any(pinging_at_close)


def test_the_thrust_is_averaged_over_enough_samples_when_the_sim_runs_fast(router, site, tmp_path):
    """At 8 times real time, 0.3 s of the vehicle's clock is two packets of telemetry: whether a
    block hangs under the drone was judged on them. The mean goes on until it has enough."""
    port = free_udp_ports(1)
    with sim_process(router, site, tmp_path / "sim.log", port, speed=8):
        link = CflibLink(f"udp://{HOST}:{port}", tmp_path / "cache", connect_timeout_s=20)
        try:
            bounded(30, "connecting the drone's link", link.connect)
            start = link._clock.now_s
            link.mean_thrust(0.3)
            assert len(link._thrust_since(start)) >= MIN_THRUST_SAMPLES
        finally:
            link.close()


@pytest.mark.timeout(120)
def test_a_lost_link_stops_the_vehicle_by_itself_and_a_reboot_frees_it(router, site, tmp_path):
    # The high-level commander flies its plan onboard, so the firmware's commander watchdog
    # never fires: a lost link left the drone hovering over the pad until its battery gave out.
    # The drone's link feeds the emergency-stop watchdog, which stops a vehicle 1 s after the
    # last feed (supervisor.c); the supervisor then locks it until a reboot (PowerSwitch).
    port = free_udp_ports(1)
    truths: list[m.SimTruth] = []
    with (
        sim_process(router, site, tmp_path / "sim.log", port),
        Radio(port) as radio,
        actor("cli", router, site) as cli,
    ):
        cli.subscribe(keys.SIM_TRUTH, truths.append)
        link = CflibLink(f"udp://{HOST}:{radio.port}", tmp_path / "cache", connect_timeout_s=20)
        bounded(30, "connecting the drone's link", link.connect)
        try:
            bounded(5, "arming", link.arm)
            bounded(10, "taking off", lambda: link.takeoff(0.3, 1.5))
            assert wait_for(lambda: bool(truths) and truths[-1].drone_m[2] > 0.25, 5), "it never climbed"
            radio.cut.set()
            cut_at = time.monotonic()
            assert wait_for(lambda: truths[-1].drone_m[2] < REST_M + 0.005, 5), "the drone stayed up"
            stopped_after = time.monotonic() - cut_at
            print(f"on the floor {stopped_after:.2f} s after the link was cut")
            assert stopped_after < 2.0, f"it took {stopped_after:.2f} s to stop"
            radio.cut.clear()
            bounded(30, "connecting again", link.connect)
            assert link.state().locked, "the supervisor locked the vehicle"
            with pytest.raises(VehicleLocked, match="reboot"):
                link.arm()
            bounded(30, "rebooting", link.reboot)
            assert not link.state().locked
            bounded(5, "arming after the reboot", link.arm)
            bounded(10, "taking off after the reboot", lambda: link.takeoff(0.2, 1.0))
            assert wait_for(lambda: truths[-1].drone_m[2] > 0.15, 5), "it did not fly after the reboot"
            bounded(10, "landing", lambda: link.land(1.0, REST_M))
        finally:
            link.close()


@pytest.mark.timeout(60)
@pytest.mark.filterwarnings("ignore::ResourceWarning")  # cflib's scan leaks the sockets of silent ports
def test_the_cflib_scan_finds_the_sim(router, site, tmp_path, monkeypatch):
    if udp_port_taken(FIRST_PORT):
        pytest.skip(f"UDP port {FIRST_PORT}, where cflib's scan looks first, is taken on this machine")
    monkeypatch.delenv("SCAN_ADDRESS", raising=False)
    with sim_process(router, site, tmp_path / "sim.log", FIRST_PORT):
        found = bounded(10, "cflib's scan", cflib.crtp.scan_interfaces)
    assert [f"udp://{HOST}:{FIRST_PORT}", ""] in found


@pytest.mark.timeout(60)
def test_garbage_on_the_wire_loses_nothing(router, site, tmp_path):
    port = free_udp_ports(1)
    hl = 0x8 << 4 | 0b1100
    log_settings = 0x5 << 4 | 0b1100 | 1
    garbage = [
        b"",
        bytes(range(40)),
        b"\x00" * 200,
        *(
            bytes((p << 4 | 0b1100 | ch,)) + b"\x01\x02\x03"
            for p in (1, 0xA, 0xB, 0xC, 0xE)
            for ch in range(4)
        ),
        *(bytes((p << 4 | 0b1100 | ch,)) for p in range(16) for ch in range(4) if (p, ch) != (0xF, 3)),
        bytes((hl,)) + b"\x07",  # takeoff, no arguments
        bytes((hl,)) + b"\x07\x00\x00\x00",  # takeoff, cut in its height
        bytes((hl,)) + b"\x0c\x00\x00\x00" + struct.pack("<ff", 0.1, 0.2),  # go_to, cut short
        bytes((hl,)) + b"\x08\x00",  # land, no height
        bytes((hl,)) + b"\x03",  # stop, no group mask
        bytes((hl,)) + b"\x00",  # group mask, no mask
        bytes((log_settings,)) + b"\x06\x07\x07\xff\xff",  # create a block of an unknown variable
        bytes((log_settings,)) + b"\x06\x08\x07\x00",  # create, a variable cut in two
        bytes((log_settings,)) + b"\x03\x63\x01",  # start a block that does not exist
        bytes((log_settings,)) + b"\x08\x63",  # start (ms), no period
        bytes((0x5 << 4 | 0b1100,)) + b"\x02\xff\x7f",  # TOC item past the end
        bytes((0x2 << 4 | 0b1100 | 1,)) + b"\xff\xff",  # read an unknown param
        bytes((0x2 << 4 | 0b1100 | 2,)) + b"\x01",  # write, no value
        bytes((0x2 << 4 | 0b1100 | 3,)) + b"\x00nogroup",  # set by name, no terminators
        bytes((0x2 << 4 | 0b1100 | 3,)) + b"\x00\xff\xfe\x00\x80\x00",  # set by name, not UTF-8
        bytes((0x9 << 4 | 0b1100 | 1,)) + b"\x01",  # arm, no on/off
        bytes((0xD << 4 | 0b1100,)) + b"\x01",  # legacy arm, no on/off
    ]
    rng = random.Random(7)
    fuzz = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 32))) for _ in range(300)]
    # Well-formed packets with values that make no sense: an armed drone told to fly to NaN, and a
    # log block that fetches a 16-bit variable as 8 bits (the firmware keeps the low byte).
    nan, inf = math.nan, math.inf
    supervisor_info = _log_index("supervisor.info")
    bad_values = [
        bytes((0x9 << 4 | 0b1100 | 1,)) + b"\x01\x01",  # arm
        bytes((hl,)) + struct.pack("<BBff?f", 7, 0, nan, 0.0, False, 1.0),  # take off to NaN m
        bytes((hl,)) + struct.pack("<BBff?f", 7, 0, 0.2, 0.0, False, nan),  # in NaN s
        bytes((hl,)) + struct.pack("<BBff?f", 7, 0, 0.2, 0.0, False, 0.5),  # a real take-off
        "wait",
        bytes((hl,)) + struct.pack("<BBBBfffff", 12, 0, 0, 0, nan, 0.0, 0.2, 0.0, 1.0),  # go_to NaN
        bytes((hl,)) + struct.pack("<BBBfffff", 4, 0, 1, 0.0, inf, 0.0, 0.0, 1.0),  # old go_to, inf
        bytes((hl,)) + struct.pack("<BBff?f", 8, 0, 0.0, 0.0, False, inf),  # land in inf s
        bytes((hl,)) + struct.pack("<BBff?f", 8, 0, 0.0, 0.0, False, 0.5),  # a real landing
        bytes((log_settings,)) + bytes((6, 9, 0x01)) + struct.pack("<H", supervisor_info),
        bytes((log_settings,)) + bytes((3, 9, 1)),  # start it at 10 ms
        "wait",
    ]
    with sim_process(router, site, tmp_path / "sim.log", port) as process:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.5)
            s.connect((HOST, port))
            # A log block of an unknown variable is refused with ENOENT, as the firmware does.
            s.send(bytes((log_settings,)) + b"\x06\x07\x07\xff\xff")
            assert s.recv(64) == bytes((log_settings,)) + b"\x06\x07\x02"
            for i, datagram in enumerate([*garbage, *fuzz, *bad_values]):
                if datagram == "wait":
                    time.sleep(0.8)
                    continue
                assert isinstance(datagram, bytes)
                s.send(datagram)
                if i % 20 == 19:
                    in_step(s)  # so that no datagram is lost to a full socket buffer
            in_step(s)
            assert process.poll() is None, f"the sim died of garbage:\n{tail(tmp_path / 'sim.log')}"
        assert wait_for(lambda: crtp_answers(port), 2), "the sim stopped answering null packets"
        with connected(f"udp://{HOST}:{port}", tmp_path / "cache") as cf:
            assert cf.param.get_value("deck.bcLighthouse4") == "1"
            stream = Stream(cf, (*POSE, "pm.vbat"), period_ms=20)
            values = stream.latest()
            assert all(math.isfinite(v) for v in values.values()), values
            assert 3.0 < values["pm.vbat"] < 4.3
            assert abs(values["stateEstimate.z"] - REST_M) < 0.01, "its deck's height"
            # A stock LogConfig that fetches as a narrower type gets the low byte, too.
            narrow = LogConfig(name="narrow", period_in_ms=20)
            narrow.add_variable("supervisor.info", "uint8_t")
            got: list[int] = []
            narrow.data_received_cb.add_callback(
                lambda stamp, data, config: got.append(data["supervisor.info"])
            )
            cf.log.add_config(narrow)
            narrow.start()
            assert wait_for(lambda: bool(got), 3), "the narrowed log block never streamed"
            assert got[-1] == stream.latest()["supervisor.info"] & 0xFF
            # And the drone still flies.
            if not cf.supervisor.is_armed:
                arm(cf)
            x, y, _ = stream.position()
            cf.high_level_commander.takeoff(0.15, 1.0)
            time.sleep(1.0)
            stream.settle((x, y, 0.15), timeout_s=4)
            cf.high_level_commander.land(REST_M, 1.0)
            time.sleep(1.0)
            stream.settle((x, y, REST_M), timeout_s=4)
        assert process.poll() is None


def test_a_battery_swap_reboots_the_vehicle_silent_while_it_boots_and_forgetting_what_it_was_told():
    from llmdrone.schemas.pad import PadLayout
    from llmdrone.sim.crazyflie import Crazyflie as Firmware
    from llmdrone.sim.crazyflie import LogBlock
    from llmdrone.sim.flight import BOOT_S
    from llmdrone.sim.world import PHYSICS_HZ, World

    def run(world: World, seconds: float) -> None:
        for _ in range(round(seconds * PHYSICS_HZ)):
            world.step()

    source = Packet(Port.LINK, 1, b"")
    world = World(PadLayout(cells=4), battery_charge=0.06, battery_swap_s=1.0)
    try:
        vehicle = world.drones[0].vehicle
        firmware = Firmware(vehicle)
        firmware.blocks[1] = LogBlock(period_s=0.01)
        vehicle.thrust_base_units = 41000.0
        run(world, 0.05)
        assert vehicle.supervisor.armed and firmware.handle(source), "a 2.1 armed itself; it answers"
        run(world, 0.9)
        assert vehicle.boots == 1, "not before the operator's delay"
        run(world, 0.2)
        assert vehicle.boots == 2 and not vehicle.supervisor.armed and vehicle.battery.voltage > 4.1
        assert firmware.handle(source) == [] and firmware.tick(1e9) == [], "silent while booting"
        run(world, BOOT_S)
        assert firmware.handle(source), "booted: the radio answers again"
        assert firmware.blocks == {} and vehicle.thrust_base_units == 36000.0, (
            "forgot its log blocks and params"
        )
        run(world, 3.0)
        assert vehicle.boots == 2, "a fresh battery is not swapped again"
    finally:
        world.close()
    nobody = World(PadLayout(cells=4), battery_charge=0.06)
    try:
        run(nobody, 2.0)
        assert nobody.drones[0].vehicle.boots == 1, "with no operator, the battery stays flat"
    finally:
        nobody.close()
