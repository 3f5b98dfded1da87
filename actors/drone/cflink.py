"""Flies a Crazyflie through stock cflib: ``radio://0/80/2M/E7E7E7E7E7`` in the lab, or
``udp://127.0.0.1:19850`` for the simulated one, with the same code.

cflib's own waits are unbounded over UDP (a SyncCrazyflie waits forever for an answer), so this
opens the link with the asynchronous API and bounds every wait itself. Telemetry comes from one
log block at 50 Hz; when it stops for ``link_timeout_s`` the link counts as lost, whichever
driver is under it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from llmdrone.actors.drone.link import BatteryLow, LinkError, PreflightError, VehicleState
from llmdrone.schemas.messages import Vec3

TELEMETRY = (
    ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw"),
    ("pm.vbat", "pm.state", "stabilizer.thrust", "supervisor.info"),
)
"""Two log blocks: a block's values fit in 26 bytes."""
TELEMETRY_PERIOD_MS = 20
MIN_THRUST_SAMPLES = 10
MAX_THRUST_WINDOWS = 8
LOW_POWER = 3
"""pm.state when the firmware has seen the battery below its low voltage for 5 s."""
ARMED_BIT, FLYING_BIT = 1, 4
LIGHTHOUSE_OK = 2
"""lighthouse.status: base station data reaches the estimator."""
VARIANCE_SETTLED = 0.001
"""As cflib's reset_estimator: the position variance has moved less than this over 10 samples."""

_drivers_ready = threading.Lock()
_drivers_done = False


def stop_pings(cf: Any) -> None:
    """Stops cflib's latency pings, waiting for its ping thread; call it before closing a link.

    cflib pings every 0.1 s from a thread of its own, also while close_link closes the socket. A
    ping that fails there runs the disconnect callbacks on the ping thread, and they join it:
    "cannot join current thread" on stderr. Once stopped, close_link's own stop does nothing."""
    cf.link_statistics.stop()


def _close_leaving_motors(cf: Any) -> None:
    """Closes a cflib link, open or half-open, and leaves the motors as they are.

    cflib's close_link sends a zero-thrust setpoint, on which the firmware stops the motors: a
    drone still in the air would fall. Closing the driver first leaves that setpoint unsent."""
    stop_pings(cf)
    if cf.link is not None:
        cf.link.close()
    cf.close_link()


class RepeatFilter(logging.Filter):
    """Lets the same warning, with the same arguments, through once per window_s.

    cflib warns for every packet of a log block it does not know. After a reconnect the vehicle
    streams the old link's blocks, 50 times a second each, until cflib resets them: hundreds of
    lines in the drone's log for one fact."""

    def __init__(self, window_s: float) -> None:
        super().__init__()
        self.window_s = window_s
        self._last: dict[tuple[str, tuple[object, ...]], float] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno != logging.WARNING:
            return True
        args = record.args if isinstance(record.args, tuple) else ()
        key, now = (str(record.msg), args), time.monotonic()
        if now - self._last.get(key, -math.inf) < self.window_s:
            return False
        self._last[key] = now
        return True


def _init_drivers() -> None:
    global _drivers_done
    with _drivers_ready:
        if not _drivers_done:
            import cflib.crtp

            cflib.crtp.init_drivers()
            logging.getLogger("cflib.crazyflie.log").addFilter(RepeatFilter(60.0))
            _drivers_done = True


class CflibLink:
    def __init__(
        self,
        uri: str,
        cache_dir: Path,
        connect_timeout_s: float = 5.0,
        link_timeout_s: float = 1.0,
        settle_timeout_s: float = 10.0,
    ) -> None:
        self.uri = uri
        self.cache_dir = cache_dir
        self.connect_timeout_s = connect_timeout_s
        self.link_timeout_s = link_timeout_s
        self.settle_timeout_s = settle_timeout_s
        self._cf: Any = None
        self._lost = ""
        self._latest: dict[str, float] = {}
        self._latest_at = 0.0
        self._clock = _VehicleClock()
        self._thrust: deque[tuple[float, float]] = deque(maxlen=500)
        self._latency_ms = 0.0
        self._data = threading.Condition()

    # --- connecting ------------------------------------------------------------------------------

    def connected(self) -> bool:
        return self._cf is not None and not self._lost and self._fresh()

    def connect(self) -> None:
        """Connect within connect_timeout_s, trying again while nothing answers yet (a sim still
        starting refuses UDP at once), then run the pre-flight checks."""
        if self.connected():
            return
        self.close()
        _init_drivers()
        deadline = time.monotonic() + self.connect_timeout_s
        why = ""
        while True:
            why = self._open(deadline - time.monotonic())
            if not why:
                break
            if time.monotonic() + 0.3 >= deadline:
                raise LinkError(f"cannot connect to the Crazyflie at {self.uri}: {why}. {_hint(self.uri)}")
            time.sleep(0.3)
        try:
            self._preflight()
        except (LinkError, PreflightError):
            self.close()
            raise
        except (AttributeError, KeyError) as exc:  # cflib's own refusals of a log block
            self.close()
            raise PreflightError(f"the Crazyflie at {self.uri} lacks what the drone needs: {exc}") from exc

    def _open(self, timeout_s: float) -> str:
        """One try at opening the link; empty on success, else why not."""
        from cflib.crazyflie import Crazyflie

        self.cache_dir.mkdir(parents=True, exist_ok=True)
        cf = Crazyflie(rw_cache=str(self.cache_dir))
        done = threading.Event()
        failure: list[str] = []

        def failed(_uri: str, message: str) -> None:
            failure.append(str(message))
            done.set()

        cf.fully_connected.add_callback(lambda uri: done.set())
        cf.connection_failed.add_callback(failed)
        cf.connection_lost.add_callback(self._on_lost)
        cf.link_statistics.latency_updated.add_callback(self._on_latency)
        self._lost = ""
        cf.open_link(self.uri)
        if done.wait(max(timeout_s, 0.1)) and not failure:
            self._cf = cf
            return ""
        _close_leaving_motors(cf)
        return failure[0].splitlines()[0] if failure else f"no answer within {self.connect_timeout_s:.0f} s"

    def _preflight(self) -> None:
        """Before the first flight: the Lighthouse deck and its base stations, a settled estimate,
        the battery, and arming."""
        cf = self._cf
        if self._param("deck.bcLighthouse4") != 1:
            raise PreflightError(
                "no Lighthouse deck on the Crazyflie (deck.bcLighthouse4 is 0): fit it and restart"
            )
        self._start_telemetry()
        status = self._log_once("lighthouse.status", "uint8_t")
        if status != LIGHTHOUSE_OK:
            raise PreflightError(
                f"the Lighthouse deck sees no usable base stations (lighthouse.status {status:.0f}): "
                "check that they are powered and calibrated (cfclient's Lighthouse tab)"
            )
        if self.state().flying:
            return  # found in the air (a restart, a lost link): the drone must land it, not check it
        self._reset_estimator()
        volts = self.state().battery_v
        if volts < 3.7:
            raise BatteryLow.at(volts)
        cf.supervisor.send_arming_request(True)
        deadline = time.monotonic() + 2.0
        while not int(self._latest.get("supervisor.info", 0)) >> ARMED_BIT & 1:
            if time.monotonic() > deadline:
                raise PreflightError("the Crazyflie did not arm: is it upright and is positioning working?")
            self._wait(0.05)

    def _param(self, name: str) -> float:
        try:
            return float(self._cf.param.get_value(name, timeout=self.connect_timeout_s))
        except KeyError:
            raise PreflightError(f"the firmware has no parameter {name}") from None
        except Exception as exc:  # cflib raises a bare Exception on its own timeout
            raise LinkError(f"reading {name} from {self.uri} failed: {exc}") from exc

    def _start_telemetry(self) -> None:
        from cflib.crazyflie.log import LogConfig

        for i, names in enumerate(TELEMETRY):
            config = LogConfig(f"llmdrone-{i}", period_in_ms=TELEMETRY_PERIOD_MS)
            for name in names:
                config.add_variable(name)
            config.data_received_cb.add_callback(self._on_telemetry)
            self._cf.log.add_config(config)
            config.start()
        everything = {name for names in TELEMETRY for name in names}
        self._wait_until(lambda: everything <= self._latest.keys(), 2.0, "no telemetry arrived")

    def _log_once(self, name: str, ctype: str) -> float:
        values = self._stream([name], ctype, period_ms=50, count=1)
        return values[0][0]

    def _stream(self, names: list[str], ctype: str, period_ms: int, count: int) -> list[list[float]]:
        """count samples of some log variables, from a log block of their own."""
        from cflib.crazyflie.log import LogConfig

        config = LogConfig("llmdrone-check", period_in_ms=period_ms)
        for name in names:
            config.add_variable(name, ctype)
        samples: list[list[float]] = []
        got = threading.Condition()

        def received(_stamp: int, data: dict[str, float], _config: Any) -> None:
            with got:
                samples.append([data[n] for n in names])
                got.notify_all()

        config.data_received_cb.add_callback(received)
        self._cf.log.add_config(config)
        config.start()
        try:
            deadline = time.monotonic() + count * period_ms / 1000 + self.connect_timeout_s
            with got:
                while len(samples) < count:
                    if self._lost or (not got.wait(0.1) and time.monotonic() > deadline):
                        raise LinkError(f"no {', '.join(names)} from {self.uri}")
            return samples[:count]
        finally:
            config.delete()

    def _reset_estimator(self) -> None:
        """cflib's reset_estimator, with a 100 ms log period and a bounded wait."""
        cf = self._cf
        cf.param.set_value("kalman.resetEstimation", "1")
        time.sleep(0.1)
        cf.param.set_value("kalman.resetEstimation", "0")
        from cflib.crazyflie.log import LogConfig

        names = ["kalman.varPX", "kalman.varPY", "kalman.varPZ"]
        config = LogConfig("llmdrone-variance", period_in_ms=100)
        for name in names:
            config.add_variable(name, "float")
        history: deque[list[float]] = deque(maxlen=10)
        settled = threading.Event()

        def received(_stamp: int, data: dict[str, float], _config: Any) -> None:
            history.append([data[n] for n in names])
            if len(history) == history.maxlen:
                spread = [max(h[i] for h in history) - min(h[i] for h in history) for i in range(3)]
                if max(spread) < VARIANCE_SETTLED:
                    settled.set()

        config.data_received_cb.add_callback(received)
        cf.log.add_config(config)
        config.start()
        try:
            if not settled.wait(self.settle_timeout_s):
                raise PreflightError(
                    f"the position estimate did not settle within {self.settle_timeout_s:.0f} s: "
                    "check the base stations' view of the deck"
                )
        finally:
            config.delete()

    # --- callbacks, on cflib's threads ------------------------------------------------------------

    def _on_telemetry(self, stamp_ms: int, data: dict[str, float], _config: Any) -> None:
        with self._data:
            self._latest = {**self._latest, **data}
            self._latest_at = time.monotonic()
            now = self._clock.tick(stamp_ms)
            if "stabilizer.thrust" in data:
                self._thrust.append((now, data["stabilizer.thrust"]))
            self._data.notify_all()

    def _on_lost(self, _uri: str, message: str) -> None:
        self._lost = str(message).splitlines()[0] if message else "the link dropped"

    def _on_latency(self, latency_ms: float) -> None:
        self._latency_ms = float(latency_ms)

    # --- flying ----------------------------------------------------------------------------------

    def takeoff(self, height_m: float, duration_s: float) -> None:
        self._hl().takeoff(height_m, duration_s)
        self._wait(duration_s)
        x, y, _ = self.state().position_m
        self._settle((x, y, height_m), 0.02, 2.0)

    def go_to(self, point_m: Vec3, duration_s: float, tolerance_m: float, settle_s: float) -> Vec3:
        x, y, z = point_m
        self._hl().go_to(x, y, z, 0.0, duration_s)
        self._wait(duration_s)
        return self._settle(point_m, tolerance_m, settle_s)

    def hover(self, seconds: float) -> None:
        self._wait(seconds)

    def land(self, duration_s: float) -> None:
        self._hl().land(0.0, duration_s)
        self._wait(duration_s + 0.3)
        self._hl().stop()

    def set_param(self, name: str, value: float) -> None:
        self._check_link()
        try:
            self._cf.param.set_value(name, str(value))
        except (KeyError, AttributeError) as exc:
            raise PreflightError(f"the firmware cannot set {name}: {exc}") from exc

    def mean_thrust(self, window_s: float) -> float:
        """The mean thrust over the next window_s of the vehicle's clock, and on until at least
        MIN_THRUST_SAMPLES have come (a sim run faster than real time, or a busy link, packs a
        window into a few packets), up to MAX_THRUST_WINDOWS windows."""
        start = self._clock.now_s
        values: list[float] = []
        for _ in range(MAX_THRUST_WINDOWS):
            self._wait(window_s)
            values = self._thrust_since(start)
            if len(values) >= MIN_THRUST_SAMPLES:
                break
        if not values:
            raise LinkError(f"no thrust telemetry from {self.uri}")
        return sum(values) / len(values)

    def _thrust_since(self, start_s: float) -> list[float]:
        with self._data:
            return [thrust for at, thrust in self._thrust if at >= start_s]

    def state(self) -> VehicleState:
        with self._data:
            d = dict(self._latest)
        info = int(d.get("supervisor.info", 0))
        return VehicleState(
            position_m=(
                d.get("stateEstimate.x", 0.0),
                d.get("stateEstimate.y", 0.0),
                d.get("stateEstimate.z", 0.0),
            ),
            yaw_deg=d.get("stateEstimate.yaw", 0.0),
            battery_v=d.get("pm.vbat", 0.0),
            battery_low=int(d.get("pm.state", 0)) == LOW_POWER,
            flying=bool(info >> FLYING_BIT & 1),
            thrust=d.get("stabilizer.thrust", 0.0),
            latency_ms=self._latency_ms,
        )

    def close(self) -> None:
        cf, self._cf = self._cf, None
        if cf is not None:
            _close_leaving_motors(cf)
        with self._data:
            self._latest, self._latest_at = {}, 0.0
            self._thrust.clear()
            self._clock = _VehicleClock()

    # --- waiting ---------------------------------------------------------------------------------

    def _hl(self) -> Any:
        self._check_link()
        return self._cf.high_level_commander

    def _fresh(self) -> bool:
        return time.monotonic() - self._latest_at < self.link_timeout_s

    def _check_link(self) -> None:
        if self._cf is None:
            raise LinkError(f"not connected to the Crazyflie at {self.uri}")
        if self._lost:
            raise LinkError(f"the link to the vehicle at {self.uri} was lost: {self._lost}")
        if self._latest_at and not self._fresh():
            raise LinkError(
                f"the link to the vehicle at {self.uri} was lost: "
                f"no telemetry for {self.link_timeout_s:.1f} s"
            )

    def _wait(self, seconds: float) -> None:
        """Let the vehicle's own clock run on by some seconds, checking the link every 20 ms."""
        deadline = self._clock.now_s + seconds
        while True:
            self._check_link()
            left = deadline - self._clock.now_s
            if left <= 0:
                return
            time.sleep(min(left, 0.02))

    def _wait_until(self, done: Any, seconds: float, what: str) -> None:
        deadline = time.monotonic() + seconds
        while not done():
            if time.monotonic() > deadline:
                raise LinkError(f"{what} from {self.uri} within {seconds:.1f} s")
            time.sleep(0.02)

    def _settle(self, point_m: Vec3, tolerance_m: float, settle_s: float) -> Vec3:
        deadline = self._clock.now_s + settle_s
        while True:
            here = self.state().position_m
            if math.dist(here, point_m) <= tolerance_m or self._clock.now_s > deadline:
                return here
            self._wait(0.02)


class _VehicleClock:
    """The vehicle's own clock, from the millisecond stamps of its log packets (24 bits, so it
    wraps every 4.6 hours). Flights are timed by it: on a Crazyflie it runs with the wall clock,
    and on a sim that runs faster than real time it runs faster, and so does the flight."""

    def __init__(self) -> None:
        self._last_ms = -1
        self._base_ms = 0
        self.now_s = 0.0

    def tick(self, stamp_ms: int) -> float:
        if self._last_ms >= 0 and stamp_ms < self._last_ms - (1 << 23):
            self._base_ms += 1 << 24
        self._last_ms = stamp_ms
        self.now_s = max(self.now_s, (self._base_ms + stamp_ms) / 1000)
        return self.now_s


def _hint(uri: str) -> str:
    if uri.startswith("udp://"):
        return "Is the sim running (`llmdrone actor sim`), on that port?"
    if uri.startswith("radio://"):
        return "Is the Crazyradio plugged in, the Crazyflie on, and the channel and address right?"
    return "Check the URI."
