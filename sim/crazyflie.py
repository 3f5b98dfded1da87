"""The simulated Crazyflie's firmware side: what it answers on each CRTP port.

The formats follow the Crazyflie firmware (CRTP protocol version 12: crtpservice.c,
platformservice.c, log.c, param_logic.c, crtp_commander_high_level.c, crtp_supervisor.c,
crtp_localization_service.c) as stock cflib 0.1.34 reads them. Only the TOC-based version 2
commands are served, as the firmware does.

The tables hold what the sim models and, after it, placeholders (group ``unmodelled``) up to
about as many variables as a stock firmware lists: its sources declare about 500 log variables
and 320 params (LOG_ADD and PARAM_ADD in src/modules, src/hal, src/drivers and src/utils of
2026.08). So a first connect, which downloads both tables and then reads every param's value,
takes as long over a slow link as a real one's.
"""

from __future__ import annotations

import errno
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

from llmdrone.sim.crtp import Packet, Port
from llmdrone.sim.flight import Vehicle

PROTOCOL_VERSION = 12
FIRMWARE_TAG = "llmdrone-sim"
LOG_VARIABLES = 480
PARAM_VARIABLES = 300
"""How many variables each table holds, placeholders included."""
LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
LOG_MAX_PAYLOAD = 26
"""A log data packet holds the block id and a 3-byte timestamp before its values."""

# Type ids of log and param variables, and their struct formats.
LOG_TYPES = {
    "uint8_t": (0x01, "<B"),
    "uint16_t": (0x02, "<H"),
    "uint32_t": (0x03, "<I"),
    "int8_t": (0x04, "<b"),
    "int16_t": (0x05, "<h"),
    "int32_t": (0x06, "<i"),
    "float": (0x07, "<f"),
    "FP16": (0x08, "<e"),
}
LOG_FORMATS = {type_id: fmt for type_id, fmt in LOG_TYPES.values()}
FP16_OVERFLOW = 65520.0
"""The smallest magnitude that rounds to infinity in IEEE half precision."""
PARAM_TYPES = {
    "int8_t": (0x00, "<b"),
    "int16_t": (0x01, "<h"),
    "int32_t": (0x02, "<i"),
    "float": (0x06, "<f"),
    "uint8_t": (0x08, "<B"),
    "uint16_t": (0x09, "<H"),
    "uint32_t": (0x0A, "<I"),
}
PARAM_READ_ONLY = 0x40

TOC_CHANNEL, PARAM_READ, PARAM_WRITE, PARAM_MISC = 0, 1, 2, 3
TOC_GET_ITEM, TOC_GET_INFO = 2, 3
LOG_SETTINGS, LOG_DATA = 1, 2
LOG_DELETE, LOG_START, LOG_STOP, LOG_RESET, LOG_CREATE, LOG_APPEND, LOG_START_MS = 2, 3, 4, 5, 6, 7, 8
SUPERVISOR_INFO, SUPERVISOR_COMMAND = 0, 1
SUPERVISOR_BITFIELD, SUPERVISOR_ARM, SUPERVISOR_RECOVER = 0x0C, 0x01, 0x02
SUPERVISOR_EMERGENCY_STOP, SUPERVISOR_EMERGENCY_STOP_WATCHDOG = 0x03, 0x04
BOOTLOADER_MAIN_OFF, BOOTLOADER_MAIN_ON, BOOTLOADER_RESET = 0x02, 0x03, 0xF0
"""The nRF bootloader's commands that cflib's PowerSwitch sends: system off, on, reset."""
LOCALIZATION_GENERIC = 1
LOCALIZATION_EMERGENCY_STOP, LOCALIZATION_EMERGENCY_STOP_WATCHDOG = 3, 4
SUPERVISOR_REPLY = 0x80
HL_GROUP_MASK, HL_STOP, HL_GO_TO, HL_TAKEOFF, HL_LAND, HL_GO_TO_2 = 0, 3, 4, 7, 8, 12


@dataclass(frozen=True)
class Variable:
    group: str
    name: str
    ctype: str
    read: Callable[[], float]
    write: Callable[[float], None] | None = None

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


class Toc:
    """A table of contents: the variables in order, and the CRC that cflib caches it under.

    The firmware chains a CRC-32 over each entry's type and name; this does the same over type,
    group and name, so that any change to the table changes the CRC."""

    def __init__(self, variables: list[Variable], type_byte: Callable[[Variable], int]) -> None:
        self.variables = variables
        self._type_byte = type_byte
        crc = 0
        for v in variables:
            crc = zlib.crc32(struct.pack("<IB", crc, type_byte(v)) + v.full_name.encode(), 0)
        self.crc = crc

    def info(self) -> bytes:
        return struct.pack("<BHI", TOC_GET_INFO, len(self.variables), self.crc)

    def item(self, index: int) -> bytes:
        if not 0 <= index < len(self.variables):
            return bytes((TOC_GET_ITEM,))
        v = self.variables[index]
        names = v.group.encode() + b"\0" + v.name.encode() + b"\0"
        return struct.pack("<BHB", TOC_GET_ITEM, index, self._type_byte(v)) + names


@dataclass
class LogBlock:
    items: list[tuple[int, Variable]] = field(default_factory=list)
    """(fetch type id, variable) in the order they are packed."""
    period_s: float | None = None
    due_s: float = 0.0

    def size(self) -> int:
        return sum(struct.calcsize(LOG_FORMATS[t]) for t, _ in self.items)


class Crazyflie:
    """Answers CRTP packets for one Vehicle and streams its log blocks."""

    def __init__(self, vehicle: Vehicle, extra_params: list[Variable] | None = None) -> None:
        self.vehicle = vehicle
        self.extra_params = extra_params or []
        self.log_toc = Toc(_padded(self._log_variables(), LOG_VARIABLES), lambda v: LOG_TYPES[v.ctype][0])
        self.params_written: list[str] = []
        self._boot()

    def _boot(self) -> None:
        """What a power-on starts from: no log blocks, every param at its default."""
        self.booted = self.vehicle.boots
        self.param_toc = Toc(
            _padded(self._param_variables() + self.extra_params, PARAM_VARIABLES),
            lambda v: PARAM_TYPES[v.ctype][0] | (0 if v.write else PARAM_READ_ONLY),
        )
        self.blocks: dict[int, LogBlock] = {}
        self.group_mask = 0

    def bootloader(self, command: int, args: bytes) -> bool:
        """A bootloader command to the radio chip, on the null port (cflib's PowerSwitch): power
        the main processor down, up, or reboot it. Whether the radio chip took it."""
        v = self.vehicle
        if not v.radio_on:
            return False
        if command == BOOTLOADER_MAIN_OFF:
            v.power_main(False)
        elif command == BOOTLOADER_MAIN_ON:
            v.power_main(True)
        elif command == BOOTLOADER_RESET and args[:1] == b"\x01":
            v.reboot()
        return True

    def on_air(self) -> bool:
        """Whether the radio answers: not while the vehicle boots. A boot forgets what was set."""
        if not self.vehicle.on_air:
            return False
        if self.booted != self.vehicle.boots:
            self._boot()
        return True

    # --- tables ----------------------------------------------------------------------------------

    def _log_variables(self) -> list[Variable]:
        v = self.vehicle

        def estimate(axis: int) -> Callable[[], float]:
            return lambda: float(v.estimate_m[axis])

        def velocity(axis: int) -> Callable[[], float]:
            return lambda: float(v.velocity_m_s[axis])

        return [
            Variable("stateEstimate", "x", "float", estimate(0)),
            Variable("stateEstimate", "y", "float", estimate(1)),
            Variable("stateEstimate", "z", "float", estimate(2)),
            Variable("stateEstimate", "vx", "float", velocity(0)),
            Variable("stateEstimate", "vy", "float", velocity(1)),
            Variable("stateEstimate", "vz", "float", velocity(2)),
            Variable("stateEstimate", "yaw", "float", lambda: math.degrees(v.yaw_rad)),
            Variable("pm", "vbat", "float", lambda: v.battery.voltage),
            Variable("pm", "state", "int8_t", lambda: v.battery.pm_state),
            Variable("pm", "batteryLevel", "uint8_t", lambda: round(100 * v.battery.charge)),
            Variable("lighthouse", "status", "uint8_t", lambda: v.lighthouse_status),
            Variable("kalman", "varPX", "float", v.position_variance),
            Variable("kalman", "varPY", "float", v.position_variance),
            Variable("kalman", "varPZ", "float", v.position_variance),
            Variable("stabilizer", "thrust", "float", lambda: v.thrust_units),
            Variable("supervisor", "info", "uint16_t", lambda: _supervisor_info(v)),
        ]

    def _param_variables(self) -> list[Variable]:
        v = self.vehicle
        state = {"estimator": 2.0, "controller": 1.0, "enHighLevel": 1.0}

        def stored(name: str) -> tuple[Callable[[], float], Callable[[float], None]]:
            return (lambda: state[name]), (lambda value: state.__setitem__(name, value))

        def reset(value: float) -> None:
            if value:
                v.reset_estimator()

        def stop(value: float) -> None:
            if value:
                v.emergency_stop()

        return [
            Variable("deck", "bcLighthouse4", "uint8_t", lambda: 1.0),
            Variable("stabilizer", "estimator", "uint8_t", *stored("estimator")),
            Variable("stabilizer", "controller", "uint8_t", *stored("controller")),
            Variable("kalman", "resetEstimation", "uint8_t", lambda: 0.0, reset),
            Variable("commander", "enHighLevel", "uint8_t", *stored("enHighLevel")),
            Variable("pm", "lowVoltage", "float", lambda: v.battery.low_v),
            Variable("pm", "criticalLowVoltage", "float", lambda: v.battery.critical_v),
            Variable("ctrlMel", "mass", "float", lambda: v.airframe.mass_kg),
            Variable("stabilizer", "stop", "uint8_t", lambda: float(v.supervisor.emergency_stop), stop),
            Variable(
                "posCtlPid",
                "thrustBase",
                "uint16_t",
                lambda: v.thrust_base_units,
                lambda value: setattr(v, "thrust_base_units", value),
            ),
            Variable("lighthouse", "method", "uint8_t", lambda: 1.0),
        ]

    # --- dispatch --------------------------------------------------------------------------------

    def handle(self, packet: Packet) -> list[Packet]:
        handlers = {
            Port.LINK: self._link,
            Port.PLATFORM: self._platform,
            Port.LOG: self._log,
            Port.PARAM: self._param,
            Port.MEM: self._mem,
            Port.HIGH_LEVEL: self._high_level,
            Port.SUPERVISOR: self._supervisor,
            Port.COMMANDER: self._commander,
            Port.GENERIC_SETPOINT: self._generic_setpoint,
            Port.LOCALIZATION: self._localization,
        }
        handler = handlers.get(Port(packet.port)) if packet.port in Port._value2member_map_ else None
        if handler is None or not self.on_air() or (not packet.data and packet.port not in (Port.LINK,)):
            return []
        try:
            return handler(packet)
        except (struct.error, IndexError, ValueError):
            return []  # a malformed packet: the firmware drops it too

    def tick(self, now_s: float) -> list[Packet]:
        """The log blocks that are due, timed by the wall clock, stamped with the vehicle's clock."""
        out: list[Packet] = []
        if not self.on_air():
            return out
        stamp_ms = int(self.vehicle.t_s * 1000) & 0xFFFFFF
        with self.vehicle.lock:
            for block_id, block in self.blocks.items():
                if block.period_s is None or now_s < block.due_s:
                    continue
                block.due_s = max(block.due_s + block.period_s, now_s)
                values = b"".join(struct.pack(LOG_FORMATS[t], _cast(t, var.read())) for t, var in block.items)
                header = struct.pack("<B", block_id) + stamp_ms.to_bytes(3, "little")
                out.append(Packet(Port.LOG, LOG_DATA, header + values))
        return out

    # --- ports -----------------------------------------------------------------------------------

    def _link(self, p: Packet) -> list[Packet]:
        if p.channel == 0:  # echo, which cflib's link statistics time
            return [p]
        if p.channel == 1:  # source: the magic string that tells cflib a Crazyflie answers
            return [Packet(Port.LINK, 1, b"Bitcraze Crazyflie".ljust(30, b"\0"))]
        return []

    def _platform(self, p: Packet) -> list[Packet]:
        if p.channel == 1:
            command = p.data[0]
            if command == 0:
                return [Packet(Port.PLATFORM, 1, struct.pack("<Bi", 0, PROTOCOL_VERSION))]
            if command in (1, 2):
                text = FIRMWARE_TAG if command == 1 else self.vehicle.model.device_type
                return [Packet(Port.PLATFORM, 1, bytes((command,)) + text.encode())]
        if p.channel == 0 and p.data[0] == 1:  # legacy arming
            ok = self.vehicle.arm(bool(p.data[1]))
            return [Packet(Port.PLATFORM, 0, bytes((1, ok, self.vehicle.supervisor.armed)))]
        return []

    def _mem(self, p: Packet) -> list[Packet]:
        if p.channel == 0 and p.data[0] == 1:  # number of memories: none
            return [Packet(Port.MEM, 0, bytes((1, 0)))]
        return []

    def _log(self, p: Packet) -> list[Packet]:
        if p.channel == TOC_CHANNEL:
            return self._toc(Port.LOG, self.log_toc, p, extra=bytes((LOG_MAX_BLOCKS, LOG_MAX_OPS)))
        if p.channel != LOG_SETTINGS:
            return []
        command = p.data[0]
        block_id = p.data[1] if len(p.data) > 1 else 0
        with self.vehicle.lock:
            result = self._log_command(command, block_id, p.data[2:])
        return [Packet(Port.LOG, LOG_SETTINGS, bytes((command, block_id, result)))]

    def _log_command(self, command: int, block_id: int, args: bytes) -> int:
        if command == LOG_RESET:
            self.blocks.clear()
            return 0
        if command == LOG_CREATE:
            if block_id in self.blocks:
                return errno.EEXIST
            if len(self.blocks) >= LOG_MAX_BLOCKS:
                return errno.ENOMEM
            self.blocks[block_id] = LogBlock()
            result = self._append(self.blocks[block_id], args)
            if result:
                del self.blocks[block_id]
            return result
        block = self.blocks.get(block_id)
        if block is None:
            return (
                errno.ENOENT
                if command in (LOG_APPEND, LOG_DELETE, LOG_START, LOG_STOP, LOG_START_MS)
                else errno.ENOEXEC
            )
        if command == LOG_APPEND:
            return self._append(block, args)
        if command == LOG_DELETE:
            del self.blocks[block_id]
        elif command in (LOG_START, LOG_START_MS):
            period_ms = args[0] * 10 if command == LOG_START else struct.unpack("<H", args[:2])[0]
            if period_ms <= 0:
                return errno.EINVAL
            block.period_s, block.due_s = period_ms / 1000, 0.0
        elif command == LOG_STOP:
            block.period_s = None
        else:
            return errno.ENOEXEC
        return 0

    def _append(self, block: LogBlock, args: bytes) -> int:
        if len(args) % 3:
            return errno.EINVAL
        added = []
        for i in range(0, len(args), 3):
            type_byte, index = args[i], struct.unpack("<H", args[i + 1 : i + 3])[0]
            fetch = type_byte & 0x0F
            if fetch not in LOG_FORMATS or not 0 <= index < len(self.log_toc.variables):
                return errno.ENOENT
            added.append((fetch, self.log_toc.variables[index]))
        if block.size() + sum(struct.calcsize(LOG_FORMATS[t]) for t, _ in added) > LOG_MAX_PAYLOAD:
            return errno.E2BIG
        block.items.extend(added)
        return 0

    def _param(self, p: Packet) -> list[Packet]:
        toc = self.param_toc
        if p.channel == TOC_CHANNEL:
            return self._toc(Port.PARAM, toc, p)
        if p.channel == PARAM_MISC:
            return self._param_by_name(p)
        index = struct.unpack("<H", p.data[:2])[0]
        if not 0 <= index < len(toc.variables):
            return [Packet(Port.PARAM, p.channel, p.data[:2] + bytes((errno.ENOENT,)))]
        v = toc.variables[index]
        fmt = PARAM_TYPES[v.ctype][1]
        if p.channel == PARAM_READ:
            with self.vehicle.lock:
                value = struct.pack(fmt, _cast_param(v.ctype, v.read()))
            return [Packet(Port.PARAM, PARAM_READ, p.data[:2] + b"\0" + value)]
        if p.channel == PARAM_WRITE:
            if v.write is None:
                return []  # read-only: the firmware ignores the write, and so does this
            (value,) = struct.unpack(fmt, p.data[2 : 2 + struct.calcsize(fmt)])
            v.write(float(value))
            self.params_written.append(v.full_name)
            return [p]
        return []

    def _param_by_name(self, p: Packet) -> list[Packet]:
        """MISC set-by-name: group\\0 name\\0 type value; answers the names and an error code."""
        if p.data[0] != 0:
            return []
        group, name, rest = p.data[1:].split(b"\0", 2)
        names = p.data[: 1 + len(group) + 1 + len(name) + 1]
        full = f"{group.decode()}.{name.decode()}"
        match = [v for v in self.param_toc.variables if v.full_name == full]
        if not match:
            return [Packet(Port.PARAM, PARAM_MISC, names + bytes((errno.ENOENT,)))]
        v = match[0]
        type_id, fmt = PARAM_TYPES[v.ctype]
        if rest[0] != type_id:
            return [Packet(Port.PARAM, PARAM_MISC, names + bytes((errno.EINVAL,)))]
        if v.write is None:
            return [Packet(Port.PARAM, PARAM_MISC, names + bytes((errno.EACCES,)))]
        v.write(float(struct.unpack(fmt, rest[1 : 1 + struct.calcsize(fmt)])[0]))
        self.params_written.append(full)
        return [Packet(Port.PARAM, PARAM_MISC, names + b"\0")]

    def _toc(self, port: Port, toc: Toc, p: Packet, extra: bytes = b"") -> list[Packet]:
        if p.data[0] == TOC_GET_INFO:
            return [Packet(port, TOC_CHANNEL, toc.info() + extra)]
        if p.data[0] == TOC_GET_ITEM:
            return [Packet(port, TOC_CHANNEL, toc.item(struct.unpack("<H", p.data[1:3])[0]))]
        return []

    def _high_level(self, p: Packet) -> list[Packet]:
        command, v = p.data[0], self.vehicle
        if command == HL_GROUP_MASK:
            self.group_mask = p.data[1]
            return []
        if not self._for_me(p.data[1]):
            return []
        if command == HL_STOP:
            v.stop()
        elif command in (HL_TAKEOFF, HL_LAND):
            _, height, yaw, current_yaw, duration = struct.unpack("<Bff?f", p.data[1:])
            _finite(height, yaw, duration)
            fly = v.takeoff if command == HL_TAKEOFF else v.land
            fly(height, None if current_yaw else yaw, duration)
        elif command == HL_GO_TO_2:
            _, relative, linear, x, y, z, yaw, duration = struct.unpack("<BBBfffff", p.data[1:])
            _finite(x, y, z, yaw, duration)
            v.go_to((x, y, z, yaw), duration, relative=bool(relative), linear=bool(linear))
        elif command == HL_GO_TO:
            _, relative, x, y, z, yaw, duration = struct.unpack("<BBfffff", p.data[1:])
            _finite(x, y, z, yaw, duration)
            v.go_to((x, y, z, yaw), duration, relative=bool(relative), linear=False)
        return []

    def _for_me(self, group_mask: int) -> bool:
        return group_mask == 0 or bool(group_mask & self.group_mask)

    def _supervisor(self, p: Packet) -> list[Packet]:
        command, v = p.data[0], self.vehicle
        if p.channel == SUPERVISOR_INFO:
            with v.lock:
                bits = _supervisor_info(v)
            if command == SUPERVISOR_BITFIELD:
                return [
                    Packet(
                        Port.SUPERVISOR, SUPERVISOR_INFO, struct.pack("<BH", SUPERVISOR_REPLY | command, bits)
                    )
                ]
            if 1 <= command <= 11:
                value = (bits >> (command - 1)) & 1
                return [Packet(Port.SUPERVISOR, SUPERVISOR_INFO, bytes((SUPERVISOR_REPLY | command, value)))]
            return []
        if command == SUPERVISOR_ARM:
            ok = v.arm(bool(p.data[1]))
            reply = bytes((SUPERVISOR_REPLY | command, ok, v.supervisor.armed))
            return [Packet(Port.SUPERVISOR, SUPERVISOR_COMMAND, reply)]
        if command == SUPERVISOR_RECOVER:
            ok = v.recover()
            reply = bytes((SUPERVISOR_REPLY | command, ok, not v.supervisor.crashed))
            return [Packet(Port.SUPERVISOR, SUPERVISOR_COMMAND, reply)]
        if command == SUPERVISOR_EMERGENCY_STOP:
            v.emergency_stop()
        elif command == SUPERVISOR_EMERGENCY_STOP_WATCHDOG:
            v.feed_watchdog()
        return []

    def _localization(self, p: Packet) -> list[Packet]:
        """The emergency stop and its watchdog as cflib sent them before protocol version 12."""
        if p.channel == LOCALIZATION_GENERIC:
            if p.data[0] == LOCALIZATION_EMERGENCY_STOP:
                self.vehicle.emergency_stop()
            elif p.data[0] == LOCALIZATION_EMERGENCY_STOP_WATCHDOG:
                self.vehicle.feed_watchdog()
        return []

    def _commander(self, p: Packet) -> list[Packet]:
        if p.channel == 0 and len(p.data) >= 14:
            _, _, _, thrust = struct.unpack("<fffH", p.data[:14])
            self.vehicle.low_level_setpoint(thrust)
        return []

    def _generic_setpoint(self, p: Packet) -> list[Packet]:
        if p.channel == 0 and p.data[0] == 0:  # the stop setpoint
            self.vehicle.low_level_setpoint(0.0)
        return []


def _supervisor_info(v: Vehicle) -> int:
    segment = v.segment
    finished = segment is None or segment.done(v.t_s)
    return v.supervisor.bitfield(hl_active=v.planner_state != "idle", hl_finished=finished, hl_disabled=False)


def _padded(variables: list[Variable], count: int) -> list[Variable]:
    """The modelled variables, then read-only placeholders that read 0 up to count in all."""
    missing = range(count - len(variables))
    return [*variables, *(Variable("unmodelled", f"v{i:03d}", "uint8_t", lambda: 0.0) for i in missing)]


def _finite(*values: float) -> None:
    """A NaN or infinite setpoint would turn the vehicle's state (position, battery) into NaN for
    good; such a packet is dropped as malformed."""
    if not all(math.isfinite(value) for value in values):
        raise ValueError(f"a high-level command with a non-finite value: {values}")


def _cast(type_id: int, value: float) -> float | int:
    """A value as a log block fetches it. As the firmware's log.c, an integer type keeps the low
    bytes of the value, so a value wider than the fetch type wraps rather than fails to pack (a
    struct.error here would end the CRTP thread); FP16 overflows to infinity, as IEEE half does."""
    fmt = LOG_FORMATS[type_id]
    if fmt == "<f":
        return value
    if fmt == "<e":
        return value if abs(value) < FP16_OVERFLOW else math.copysign(math.inf, value)
    bits = 8 * struct.calcsize(fmt)
    low = round(value) & ((1 << bits) - 1)
    return low - (1 << bits) if fmt.islower() and low >> (bits - 1) else low


def _cast_param(ctype: str, value: float) -> float | int:
    return value if ctype == "float" else round(value)
