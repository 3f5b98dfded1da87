"""Flies a Crazyflie through stock cflib: ``radio://0/80/2M/E7E7E7E7E7`` in the lab, or
``udp://127.0.0.1:19850`` for the simulated one, with the same code.

cflib's own waits are unbounded over UDP (a SyncCrazyflie waits forever for an answer), so this
opens the link with the asynchronous API and bounds every wait itself: connect_timeout_s for
anything to answer, then download_timeout_s for a first connect to download the firmware's
tables over a radio (cflib caches them by their CRC, in cache_dir, for the next). Telemetry comes
from log blocks at 50 Hz; when it stops for ``link_timeout_s`` the link counts as lost,
whichever driver is under it.

While the link is up the emergency-stop watchdog is fed (supervisor.c stops a vehicle 1 s after
the last), so a link that is lost stops the vehicle by itself. While the vehicle flies, every
wait checks what a flight cannot go on with: the battery, the Lighthouse, the estimate's
variance and the fence.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from llmdrone.actors.drone.link import (
    BatteryLow,
    BatteryRanLow,
    InFlightFault,
    LinkError,
    PreflightError,
    VehicleLocked,
    VehicleState,
    VehicleStopped,
)
from llmdrone.schemas.messages import Vec3

TELEMETRY = (
    ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw"),
    ("pm.vbat", "pm.state", "stabilizer.thrust", "supervisor.info"),
    ("lighthouse.status", "kalman.varPX", "kalman.varPY", "kalman.varPZ"),
)
"""Three log blocks: a block's values fit in 26 bytes."""
TELEMETRY_PERIOD_MS = 20
MIN_THRUST_SAMPLES = 10
MAX_THRUST_WINDOWS = 8
LOW_POWER = 3
"""pm.state when the firmware has seen the battery below its low voltage for 5 s."""
CAN_FLY_BIT, FLYING_BIT, LOCKED_BIT, CRASHED_BIT = 3, 4, 6, 7
"""supervisor.info's bits, as cflib's Supervisor names them."""
ARM_TIMEOUT_S = 2.0
PLATFORM_VERSION_CHANNEL = 1
ANSWER_WAIT_S = 1.0
LOG_PORT, LOG_DATA_CHANNEL = 5, 2
DOWNLOAD_STALL_S = 2.0
"""A first connect whose tables stop coming this long has lost a request: it starts again."""
"""How long one try at opening the link waits for any answer before it starts again."""
WATCHDOG_EVERY_S = 0.25
"""How often the emergency-stop watchdog is fed: four times within the firmware's 1 s."""
NEEDED_PARAMS = ("deck.bcLighthouse4", "kalman.resetEstimation", "posCtlPid.thrustBase", "ctrlMel.mass")
"""The params the drone reads or sets: a stock firmware's (ctrlMel.mass is the Mellinger
controller's, compiled into every build, and holds the mass the thrust base is for)."""
MAX_FLIGHT_VARIANCE = 0.01
"""A position variance (m^2) over this in flight, a 10 cm deviation, means positioning is lost."""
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


def open_link(
    uri: str,
    cache_dir: Path,
    answer_wait_s: float,
    download_timeout_s: float,
    on_lost: Callable[[str, str], None] | None = None,
) -> tuple[Any, str]:
    """One bounded try at a stock cflib link, from open_link to fully connected (the log and
    param tables, from cache_dir where they are cached, and every param value): the Crazyflie and
    "", or None and why not, with the half-open link closed and the motors left as they are.

    A vehicle still booting drops what it gets, and cflib asks once: a caller tries again soon.
    Once it answers, the tables and the param values come down: seconds over a radio, which
    resends what it loses. cflib asks for each entry once, so a download that stops for
    DOWNLOAD_STALL_S is given up, for the caller to start again."""
    from cflib.crazyflie import Crazyflie

    cache_dir.mkdir(parents=True, exist_ok=True)
    cf = Crazyflie(rw_cache=str(cache_dir))
    done, answered = threading.Event(), threading.Event()
    failure: list[str] = []

    def failed(_uri: str, message: str) -> None:
        failure.append(str(message))
        done.set()
        answered.set()

    cf.fully_connected.add_callback(lambda _uri: done.set())
    cf.link_established.add_callback(lambda _uri: answered.set())
    cf.connection_failed.add_callback(failed)
    if on_lost is not None:
        cf.connection_lost.add_callback(on_lost)
    heard = [time.monotonic()]

    def progress(packet: Any) -> None:
        # Log data is not progress: a vehicle streams an old link's blocks until told not to.
        if (packet.port, packet.channel) != (LOG_PORT, LOG_DATA_CHANNEL):
            heard[0] = time.monotonic()

    cf.packet_received.add_callback(progress)
    cf.open_link(uri)
    why = f"no answer within {answer_wait_s:.1f} s"
    if answered.wait(answer_wait_s):
        deadline = time.monotonic() + download_timeout_s
        while not done.wait(0.05):
            if time.monotonic() - heard[0] > DOWNLOAD_STALL_S:
                why = f"its log and param tables stopped coming for {DOWNLOAD_STALL_S:.0f} s"
                break
            if time.monotonic() > deadline:
                why = f"its tables did not download within {download_timeout_s:.0f} s"
                break
    if done.is_set() and not failure:
        return cf, ""
    close_leaving_motors(cf)
    return None, failure[0].splitlines()[0] if failure else why


def close_leaving_motors(cf: Any) -> None:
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
        download_timeout_s: float = 60.0,
    ) -> None:
        self.uri = uri
        self.cache_dir = cache_dir
        self.connect_timeout_s = connect_timeout_s
        self.download_timeout_s = download_timeout_s
        self.needed_params = list(NEEDED_PARAMS)
        """Checked before the first flight; the drone adds magnet.active for a switchable magnet."""
        self.fence: Callable[[Vec3], bool] = lambda point: True
        """Whether an estimate is inside the flight volume; the drone sets it."""
        self.link_timeout_s = link_timeout_s
        self.settle_timeout_s = settle_timeout_s
        self._cf: Any = None
        self._lost = ""
        self._latest: dict[str, float] = {}
        self._latest_at = 0.0
        self._clock = _VehicleClock()
        self._thrust: deque[tuple[float, float]] = deque(maxlen=500)
        self._latency_ms = 0.0
        self.connect_s = 0.0
        self._data = threading.Condition()
        self._in_flight = False
        """Between a take-off and the end of a landing: the flight checks run."""

    # --- connecting ------------------------------------------------------------------------------

    def connected(self) -> bool:
        return self._cf is not None and not self._lost and self._fresh()

    def connect(self, preflight: bool = True) -> None:
        """Connect within connect_timeout_s, trying again while nothing answers yet (a sim still
        starting refuses UDP at once), start the telemetry, then run the pre-flight checks
        (`drone check` leaves them out, to report on a vehicle that would fail them)."""
        if self.connected():
            return
        self.close()
        _init_drivers()
        started = time.monotonic()
        deadline = started + self.connect_timeout_s
        why = ""
        while True:
            why = self._open(deadline - time.monotonic())
            if not why:
                break
            if time.monotonic() + 0.3 >= deadline:
                within = f"in {self.connect_timeout_s:.0f} s"
                raise LinkError(
                    f"cannot connect to the Crazyflie at {self.uri} {within}: {why}. {_hint(self.uri)}"
                )
            time.sleep(0.3)
        self.connect_s = time.monotonic() - started
        try:
            self._start_telemetry()
            if preflight:
                self._preflight()
        except (LinkError, PreflightError):
            self.close()
            raise
        except (AttributeError, KeyError) as exc:  # cflib's own refusals of a log block
            self.close()
            raise PreflightError(f"the Crazyflie at {self.uri} lacks what the drone needs: {exc}") from exc

    def _open(self, timeout_s: float) -> str:
        """One try at opening the link; empty on success, else why not."""
        self._lost = ""
        answer_wait_s = min(max(timeout_s, 0.1), ANSWER_WAIT_S)
        cf, why = open_link(self.uri, self.cache_dir, answer_wait_s, self.download_timeout_s, self._on_lost)
        if cf is None:
            return why
        cf.link_statistics.latency_updated.add_callback(self._on_latency)
        self._cf = cf
        self._start_watchdog(cf)
        return ""

    def _start_watchdog(self, cf: Any) -> None:
        """Feed the emergency-stop watchdog for as long as this link is the one open: every
        WATCHDOG_EVERY_S of the vehicle's clock or of the wall's, whichever comes first, since
        its 1 s runs on the vehicle's clock, which a sim may run faster than real time."""

        def feed() -> None:
            fed_wall, fed_vehicle = -math.inf, -math.inf
            while self._cf is cf and not self._lost:
                wall, vehicle = time.monotonic(), self._clock.now_s
                if max(wall - fed_wall, vehicle - fed_vehicle) >= WATCHDOG_EVERY_S:
                    try:
                        cf.supervisor.send_emergency_stop_watchdog()
                    except Exception:  # a link closing under it: cflib raises what its driver does
                        return
                    fed_wall, fed_vehicle = wall, vehicle
                time.sleep(0.01)

        threading.Thread(target=feed, name="drone-watchdog", daemon=True).start()

    def _preflight(self) -> None:
        """Before the first flight: the params the drone needs, the Lighthouse deck and its base
        stations, a settled estimate and the battery. Arming is before each take-off (arm)."""
        missing = [name for name in self.needed_params if not self.has_param(name)]
        if missing:
            raise PreflightError(
                f"the firmware of the Crazyflie at {self.uri} has no {', '.join(missing)}: "
                "is it a stock firmware of 2023 or later, and, for --magnet switchable, the magnet deck's?"
            )
        if self._param("deck.bcLighthouse4") != 1:
            raise PreflightError(
                "no Lighthouse deck on the Crazyflie (deck.bcLighthouse4 is 0): fit it and restart"
            )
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

    def has_param(self, name: str) -> bool:
        return self._cf.param.toc.get_element_by_complete_name(name) is not None

    def arm(self) -> None:
        """Before each take-off. A Crazyflie 2.1 Brushless disarms 3 s after every landing and
        30 s after arming without a take-off, and its high-level commander drops a take-off
        while the supervisor says it cannot fly (supervisor.c, crtp_commander_high_level.c)."""
        self._check_link()
        bits = self._supervisor_bits()
        if bits >> LOCKED_BIT & 1:
            raise VehicleLocked(
                f"the Crazyflie at {self.uri} is locked by its supervisor (an emergency stop, a lost "
                "link's watchdog, or a free fall): only a reboot frees it; the drone reboots it "
                "when it has landed, or power-cycle it by hand"
            )
        if bits >> CRASHED_BIT & 1:
            self._cf.supervisor.send_crash_recovery_request()
        if not bits >> CAN_FLY_BIT & 1:
            self._cf.supervisor.send_arming_request(True)
        deadline = time.monotonic() + ARM_TIMEOUT_S
        while not self._supervisor_bits() >> CAN_FLY_BIT & 1:
            if time.monotonic() > deadline:
                crashed = self._supervisor_bits() >> CRASHED_BIT & 1
                raise PreflightError(
                    f"the Crazyflie at {self.uri} cannot fly: "
                    + (
                        "it still reads as crashed after a recovery request; is it upright?"
                        if crashed
                        else f"it did not arm within {ARM_TIMEOUT_S:.0f} s; is it upright and still?"
                    )
                )
            time.sleep(0.02)

    def platform_text(self, command: int) -> str:
        """What the platform service answers to a version command: 1 the firmware's tag, 2 the
        device type (CF21 for a Crazyflie 2.1, C21B for a Brushless); "" when nothing comes."""
        from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

        got: list[str] = []
        done = threading.Event()

        def answered(packet: Any) -> None:
            if packet.channel == PLATFORM_VERSION_CHANNEL and packet.data[:1] == bytes((command,)):
                got.append(bytes(packet.data[1:]).decode("utf-8", "replace").rstrip("\0"))
                done.set()

        self._check_link()
        self._cf.add_port_callback(CRTPPort.PLATFORM, answered)
        try:
            packet = CRTPPacket()
            packet.set_header(CRTPPort.PLATFORM, PLATFORM_VERSION_CHANNEL)
            packet.data = (command,)
            self._cf.send_packet(packet)
            done.wait(self.connect_timeout_s)
        finally:
            self._cf.remove_port_callback(CRTPPort.PLATFORM, answered)
        return got[0] if got else ""

    def params_named(self, group: str) -> list[str]:
        """Every param of a group that the firmware lists."""
        return sorted(f"{group}.{name}" for name in self._cf.param.toc.toc.get(group, {}))

    def telemetry(self) -> dict[str, float]:
        """The latest value of every telemetry variable."""
        with self._data:
            return dict(self._latest)

    def _supervisor_bits(self) -> int:
        with self._data:
            return int(self._latest.get("supervisor.info", 0))

    def reboot(self) -> None:
        """Power-cycle the vehicle's main processor, as cflib's PowerSwitch does through a
        Crazyradio (its nRF stays on and takes the bootloader's command), and connect again."""
        from cflib.utils.power_switch import PowerSwitch

        self.close()
        switch = PowerSwitch(self.uri)
        try:
            switch.stm_power_cycle()
        except Exception as exc:  # cflib raises a bare Exception when nothing acknowledges
            raise LinkError(f"could not reboot the Crazyflie at {self.uri}: {exc}") from exc
        finally:
            switch.close()
        self.connect()

    def get_param(self, name: str) -> float:
        self._check_link()
        return self._param(name)

    def emergency_stop(self) -> None:
        cf = self._cf
        if cf is None:
            raise LinkError(f"not connected to the Crazyflie at {self.uri}")
        cf.supervisor.send_emergency_stop()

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
        self._in_flight = True
        self._wait(duration_s)
        x, y, _ = self.state().position_m
        self._settle((x, y, height_m), 0.02, 2.0)

    def go_to(
        self, point_m: Vec3, duration_s: float, tolerance_m: float, settle_s: float, yaw_deg: float = 0.0
    ) -> Vec3:
        x, y, z = point_m
        self._hl().go_to(x, y, z, math.radians(yaw_deg), duration_s)
        self._wait(duration_s)
        return self._settle(point_m, tolerance_m, settle_s)

    def hover(self, seconds: float) -> None:
        self._wait(seconds)

    def land(self, duration_s: float, height_m: float = 0.0) -> None:
        """Down to height_m (the floor's height of the reference point), then motors off. No
        flight checks on the way: this is what a fault ends with."""
        self._in_flight = False
        self._hl().land(height_m, duration_s)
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
            can_fly=bool(info >> CAN_FLY_BIT & 1),
            locked=bool(info >> LOCKED_BIT & 1),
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
            close_leaving_motors(cf)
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
        """Let the vehicle's own clock run on by some seconds, checking the link, and in flight
        the vehicle, every 20 ms."""
        deadline = self._clock.now_s + seconds
        while True:
            self._check_link()
            if self._in_flight:
                self._check_flight()
            left = deadline - self._clock.now_s
            if left <= 0:
                return
            time.sleep(min(left, 0.02))

    def _check_flight(self) -> None:
        """Raise InFlightFault for what a flight cannot go on with. The firmware itself only
        shuts down on a battery critical for 5 s (pm_stm32f4.c), wherever the vehicle is."""
        with self._data:
            d = dict(self._latest)
        if int(d.get("pm.state", 0)) == LOW_POWER:
            self._in_flight = False
            raise BatteryRanLow(
                f"the battery ran low in flight ({d.get('pm.vbat', 0.0):.2f} V, under the firmware's "
                "low voltage for 5 s)"
            )
        if int(d.get("lighthouse.status", LIGHTHOUSE_OK)) != LIGHTHOUSE_OK:
            self._in_flight = False
            raise InFlightFault(
                "the Lighthouse base stations went out of view in flight (lighthouse.status "
                f"{d.get('lighthouse.status', 0):.0f})",
                land_in_place=True,
            )
        variance = max(d.get(f"kalman.varP{axis}", 0.0) for axis in "XYZ")
        if variance > MAX_FLIGHT_VARIANCE:
            self._in_flight = False
            raise InFlightFault(
                f"the position estimate's variance rose to {variance:.3g} m^2 in flight "
                f"(over {MAX_FLIGHT_VARIANCE:g}): positioning is not to be trusted",
                land_in_place=True,
            )
        if int(d.get("supervisor.info", 0)) >> LOCKED_BIT & 1:
            self._in_flight = False
            raise VehicleStopped(
                "the vehicle was stopped in flight: its supervisor locked the motors (an emergency "
                "stop, or its watchdog after a lost link)"
            )
        here = (d.get("stateEstimate.x", 0.0), d.get("stateEstimate.y", 0.0), d.get("stateEstimate.z", 0.0))
        if not self.fence(here):
            self._in_flight = False
            raise InFlightFault(f"the drone left the flight volume, at {here}", land_in_place=True)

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
