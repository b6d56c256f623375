"""A Dynamixel Protocol 2.0 bus emulator serving XM430 control tables over a pseudo-terminal.

The vendor SDK and the real driver open the pty's slave (or a symlink to it) exactly as they
would open a USB adapter. The emulator answers ping, read, write, reg write/action, reboot, sync
read, sync write, bulk read and bulk write; checks CRCs (a corrupt instruction addressed to a
served ID gets a CRC error status) and undoes byte stuffing; answers with data range, data
length, access and instruction errors where an XM430 would; sets the Alert bit and the Hardware
Error Status bits of injected faults (and shuts torque off for the bits in the Shutdown mask);
stays silent for IDs it does not serve. Each servo has a first-order model so Present Position
and Present Velocity follow the goals, capped at the Velocity Limit.

Bus Watchdog (98), as the XM430 e-manual gives it for firmware 38 and later: 1..127 arms it (units
of 20 ms), 0 disarms it and clears its error, anything else written is a Data Range error. While
Torque Enable is 1, a servo whose last instruction packet is older than the setting stops at once
(Profile Velocity and Acceleration taken as 0): in velocity mode Goal Velocity becomes 0 and the
shaft follows with the model's time constant, as it follows any goal step; in position modes Goal
Position becomes the present position. Bus Watchdog then reads -1, and until 0 is written to it
the Goal registers (PWM, Current, Velocity, Position) refuse writes with a Data Range error (a
sync or bulk write, which has no status, is simply not applied), and so does a write of 1..127
(the emulator's choice: only 0 clears). More packets do not clear it; a reboot does (it is RAM).
The motion is split at the instant of expiry, so the model stops exactly then, whether or not
anyone is talking: the pty thread wakes at the next expiry even when the bus is quiet.

What feeds a servo's watchdog: every instruction packet with a good CRC that the servo takes as
meant for it, whatever its outcome: one to its own ID; a broadcast ping, write, reg write or
action; a sync or bulk read or write that lists its ID. A sync or bulk packet that leaves it out
does not feed it (a servo its controller stopped addressing stops too), nor do status packets,
corrupt packets, or packets that arrive while it reboots.

Fidelity notes: a pty has no wire, so replies arrive as fast as the threads run (the benchmark
computes the 1 Mbps wire time from byte counts). Replies to sync and bulk reads come in the
order of the request, skipping IDs that do not answer. The emulator only speaks Protocol 2.0.
The control table is the XM430-W350's (e-manual); the addresses the robot description lists
are checked against it when an emulator is built.
"""

from __future__ import annotations

import errno
import os
import re
import select
import sys
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from robot_agent.description import RobotDescription, load_description
from robot_agent.servos.protocol import (
    ALERT,
    BROADCAST_ID,
    BUS_WATCHDOG_EXPIRED,
    BUS_WATCHDOG_MAX,
    BUS_WATCHDOG_UNIT_S,
    CorruptPacket,
    HardwareError,
    Instruction,
    Packet,
    PacketParser,
    StatusError,
    encode_status,
)
from robot_agent.servos.sim import approach, relax
from robot_agent.servos.units import SECONDS_PER_MINUTE, to_signed, to_unsigned

# -- the XM430-W350 control table (device facts from the ROBOTIS e-manual) -------------------------

TABLE_SIZE = 662  # through Indirect Data 56
FIRMWARE_VERSION = 46
BAUD_CODES = {9600: 0, 57600: 1, 115200: 2, 1000000: 3, 2000000: 4, 3000000: 5, 4000000: 6, 4500000: 7}
EXTENDED_POSITION_RANGE = 1048575
HOMING_OFFSET_RANGE = 1044479
OPERATING_MODES = frozenset({0, 1, 3, 4, 5, 16})
POSITION_MODES = frozenset({3, 4, 5})  # position, extended, current-based position
VELOCITY_MODE = 1
GOAL_REGISTERS = frozenset({"goal_pwm", "goal_current", "goal_velocity", "goal_position"})  # read-only after expiry
RETURN_DELAY_UNIT_S = 2e-6
# model constants of the emulated servo (not robot numbers)
DEFAULT_TIME_CONSTANT_S = 0.05
AMBIENT_TEMPERATURE_C = 30
OVERHEAT_TEMPERATURE_C = 85


@dataclass(frozen=True)
class Register:
    name: str
    address: int
    size: int
    writable: bool
    eeprom: bool
    initial: int = 0
    signed: bool = False


def _xm430_registers(model_number: int) -> tuple[Register, ...]:
    R = Register
    return (
        R("model_number", 0, 2, False, True, model_number),
        R("model_information", 2, 4, False, True, 0),
        R("firmware_version", 6, 1, False, True, FIRMWARE_VERSION),
        R("id", 7, 1, True, True, 1),
        R("baud_rate", 8, 1, True, True, 1),
        R("return_delay_time", 9, 1, True, True, 250),
        R("drive_mode", 10, 1, True, True, 0),
        R("operating_mode", 11, 1, True, True, 3),
        R("secondary_id", 12, 1, True, True, 255),
        R("protocol_type", 13, 1, True, True, 2),
        R("homing_offset", 20, 4, True, True, 0, True),
        R("moving_threshold", 24, 4, True, True, 10),
        R("temperature_limit", 31, 1, True, True, 80),
        R("max_voltage_limit", 32, 2, True, True, 160),
        R("min_voltage_limit", 34, 2, True, True, 95),
        R("pwm_limit", 36, 2, True, True, 885),
        R("current_limit", 38, 2, True, True, 1193),
        R("acceleration_limit", 40, 4, True, True, 32767),
        R("velocity_limit", 44, 4, True, True, 350),
        R("max_position_limit", 48, 4, True, True, 4095),
        R("min_position_limit", 52, 4, True, True, 0),
        R("shutdown", 63, 1, True, True, 52),
        R("torque_enable", 64, 1, True, False, 0),
        R("led", 65, 1, True, False, 0),
        R("status_return_level", 68, 1, True, False, 2),
        R("registered_instruction", 69, 1, False, False, 0),
        R("hardware_error_status", 70, 1, False, False, 0),
        R("velocity_i_gain", 76, 2, True, False, 1920),
        R("velocity_p_gain", 78, 2, True, False, 100),
        R("position_d_gain", 80, 2, True, False, 0),
        R("position_i_gain", 82, 2, True, False, 0),
        R("position_p_gain", 84, 2, True, False, 800),
        R("feedforward_2nd_gain", 88, 2, True, False, 0),
        R("feedforward_1st_gain", 90, 2, True, False, 0),
        R("bus_watchdog", 98, 1, True, False, 0, True),
        R("goal_pwm", 100, 2, True, False, 0, True),
        R("goal_current", 102, 2, True, False, 0, True),
        R("goal_velocity", 104, 4, True, False, 0, True),
        R("profile_acceleration", 108, 4, True, False, 0),
        R("profile_velocity", 112, 4, True, False, 0),
        R("goal_position", 116, 4, True, False, 0, True),
        R("realtime_tick", 120, 2, False, False, 0),
        R("moving", 122, 1, False, False, 0),
        R("moving_status", 123, 1, False, False, 0),
        R("present_pwm", 124, 2, False, False, 0, True),
        R("present_current", 126, 2, False, False, 0, True),
        R("present_velocity", 128, 4, False, False, 0, True),
        R("present_position", 132, 4, False, False, 0, True),
        R("velocity_trajectory", 136, 4, False, False, 0, True),
        R("position_trajectory", 140, 4, False, False, 0, True),
        R("present_input_voltage", 144, 2, False, False, 0),
        R("present_temperature", 146, 1, False, False, 0),
    ) + tuple(R(f"indirect_address_{i + 1}", 168 + 2 * i, 2, True, False, 224 + i) for i in range(28)) + tuple(
        R(f"indirect_data_{i + 1}", 224 + i, 1, True, False, 0) for i in range(28)
    )


class EmulatorError(RuntimeError):
    pass


@dataclass(frozen=True)
class WatchdogTrip:
    """One Bus Watchdog expiry: which servo, when (on the emulator's clock), and how it stopped."""

    id: int
    t: float  # s, the emulator's clock (time.monotonic by default): the instant of expiry
    setting_s: float  # the interval without an instruction packet that it allowed
    stop: str  # "goal velocity 0" or "holding position N"

    def __str__(self) -> str:
        return (
            f"servo {self.id}: bus watchdog expired after {self.setting_s * 1000:.0f} ms without an instruction "
            f"packet at t={self.t:.6f}: stopped ({self.stop})"
        )

    @classmethod
    def parse(cls, line: str) -> WatchdogTrip | None:
        """The trip a line printed by ``mirrax servo-emulator`` reports (None: not such a line)."""
        m = _TRIP_LINE.fullmatch(line.strip())
        if m is None:
            return None
        return cls(int(m["id"]), float(m["t"]), int(m["ms"]) / 1000, m["stop"])


_TRIP_LINE = re.compile(
    r"servo (?P<id>\d+): bus watchdog expired after (?P<ms>\d+) ms without an instruction packet "
    r"at t=(?P<t>[-\d.]+): stopped \((?P<stop>[^)]*)\)"
)


def control_table(desc: RobotDescription) -> dict[str, Register]:
    """The XM430 table, checked against the description's (address, size) for every entry it has."""
    regs = {r.name: r for r in _xm430_registers(desc.servos.model_number)}
    for name, (addr, size) in desc.servos.control_table.items():
        r = regs.get(name)
        if r is None or (r.address, r.size) != (addr, size):
            have = f"({r.address}, {r.size})" if r else "nothing"
            raise EmulatorError(f"description servos.control_table.{name} = ({addr}, {size}) but the XM430 has {have}")
    return regs


# -- one emulated servo --------------------------------------------------------------------------


class EmulatedServo:
    """An XM430's control table plus a first-order model of its motion (in ticks)."""

    def __init__(self, dxl_id: int, emu: BusEmulator) -> None:
        self.id = dxl_id
        self.emu = emu
        self.mem = bytearray(TABLE_SIZE)
        self.silent = False  # never replies (a cut TX line), but still obeys what it hears
        self.boot_until = 0.0
        self.persistent = HardwareError.NONE
        self.load_current = 0  # present current (units) while torque is on
        self.temperature = AMBIENT_TEMPERATURE_C
        self.voltage = emu.nominal_voltage_units
        self.shaft = 0.0  # ticks, without homing offset
        self.velocity = 0.0  # velocity units
        self.pending: tuple[int, bytes] | None = None  # reg write
        self.last_instruction = emu.clock()  # s: the last instruction packet that fed its Bus Watchdog
        self._power_on(eeprom=True)

    # registers
    def reg(self, name: str) -> Register:
        return self.emu.registers[name]

    def get(self, name: str) -> int:
        r = self.reg(name)
        raw = int.from_bytes(self.mem[r.address : r.address + r.size], "little")
        return to_signed(raw, r.size) if r.signed else raw

    def set(self, name: str, value: int) -> None:
        r = self.reg(name)
        self.mem[r.address : r.address + r.size] = to_unsigned(int(value), r.size).to_bytes(r.size, "little")

    def _power_on(self, eeprom: bool) -> None:
        for r in self.emu.registers.values():
            if eeprom or not r.eeprom:
                self.set(r.name, r.initial)
        if eeprom:
            self.set("id", self.id)
            self.set("baud_rate", BAUD_CODES.get(self.emu.baud, BAUD_CODES[1000000]))
            self.set("return_delay_time", self.emu.return_delay_time)
        self.velocity = 0.0
        self.set("hardware_error_status", int(self.persistent))
        if not self.persistent & HardwareError.OVERHEATING:
            self.temperature = AMBIENT_TEMPERATURE_C
        if not self.persistent & HardwareError.INPUT_VOLTAGE:
            self.voltage = self.emu.nominal_voltage_units
        self._refresh(0.0)
        self.set("goal_position", self.get("present_position"))

    @property
    def hardware_error(self) -> HardwareError:
        return HardwareError(self.get("hardware_error_status"))

    def raise_error(self, bits: HardwareError) -> None:
        self.set("hardware_error_status", int(self.hardware_error | bits))
        if bits & HardwareError.OVERHEATING:
            self.temperature = max(self.temperature, OVERHEAT_TEMPERATURE_C)
        if bits & HardwareError.INPUT_VOLTAGE:
            self.voltage = self.get("min_voltage_limit") - 1
        if self.get("hardware_error_status") & self.get("shutdown"):
            self.set("torque_enable", 0)

    def reboot(self, now: float) -> None:
        self.pending = None
        self._power_on(eeprom=False)
        self.boot_until = now + self.emu.boot_time_s

    # Bus Watchdog
    def watchdog_deadline(self) -> float | None:
        """When the Bus Watchdog expires unless an instruction packet comes first (None: not watching)."""
        setting = self.get("bus_watchdog")
        if setting <= 0 or self.get("torque_enable") != 1:
            return None
        return self.last_instruction + setting * BUS_WATCHDOG_UNIT_S

    @property
    def watchdog_expired(self) -> bool:
        return self.get("bus_watchdog") == BUS_WATCHDOG_EXPIRED

    def expire_watchdog(self, t: float) -> WatchdogTrip:
        """Stop at once and flag the error (call with the motion advanced to ``t``)."""
        setting_s = self.get("bus_watchdog") * BUS_WATCHDOG_UNIT_S
        if self.get("operating_mode") in POSITION_MODES:
            self.set("goal_position", self.get("present_position"))
            stop = f"holding position {self.get('goal_position')}"
        else:
            self.set("goal_velocity", 0)
            stop = "goal velocity 0"
        self.set("bus_watchdog", BUS_WATCHDOG_EXPIRED)
        return WatchdogTrip(self.id, t, setting_s, stop)

    # dynamics
    def _ticks_per_s(self, velocity_units: float) -> float:
        return velocity_units * self.emu.velocity_unit_rpm / SECONDS_PER_MINUTE * self.emu.ticks_per_turn

    def advance(self, dt: float) -> None:
        if dt > 0:
            tau = self.emu.time_constant_s
            vlim = self.get("velocity_limit")
            mode = self.get("operating_mode")
            torque = self.get("torque_enable") == 1
            if torque and mode in POSITION_MODES:
                vmax = self._ticks_per_s(vlim)
                target = self.get("goal_position") - self.get("homing_offset")
                self.shaft, vt = approach(self.shaft, target, vmax, tau, dt)
                self.velocity = vt / self._ticks_per_s(1.0)
            else:
                goal = self.get("goal_velocity") if (torque and mode == VELOCITY_MODE) else 0
                goal = max(-vlim, min(vlim, goal))
                self.velocity, dx_units = relax(self.velocity, goal, tau, dt)
                self.shaft += self._ticks_per_s(dx_units)
        self._refresh(dt)

    def _refresh(self, dt: float) -> None:
        pos = round(self.shaft) + self.get("homing_offset")
        pos = max(-(1 << 31), min((1 << 31) - 1, pos))
        self.set("present_position", pos)
        vel = round(self.velocity)
        self.set("present_velocity", vel)
        torque = self.get("torque_enable") == 1
        cur = self.load_current if torque else 0
        self.set("present_current", max(-(1 << 15), min((1 << 15) - 1, cur)))
        self.set("present_input_voltage", self.voltage)
        self.set("present_temperature", self.temperature)
        self.set("moving", int(abs(vel) > self.get("moving_threshold")))
        self.set("velocity_trajectory", self.get("goal_velocity") if self.get("operating_mode") == VELOCITY_MODE else vel)
        self.set("position_trajectory", self.get("goal_position") if torque else pos)
        tick = (self.get("realtime_tick") + round(dt * 1000)) % 32768
        self.set("realtime_tick", tick)

    # instruction semantics
    def _range(self, r: Register) -> tuple[int, int] | frozenset[int] | None:
        n = r.name
        if n in GOAL_REGISTERS and self.watchdog_expired:
            return frozenset()  # read-only until Bus Watchdog is cleared
        if n == "bus_watchdog":
            return (0, 0) if self.watchdog_expired else (0, BUS_WATCHDOG_MAX)
        if n == "operating_mode":
            return OPERATING_MODES
        if n == "goal_velocity":
            v = self.get("velocity_limit")
            return (-v, v)
        if n == "goal_position":
            if self.get("operating_mode") == 3:
                return (self.get("min_position_limit"), self.get("max_position_limit"))
            return (-EXTENDED_POSITION_RANGE, EXTENDED_POSITION_RANGE)
        if n == "goal_current":
            c = self.get("current_limit")
            return (-c, c)
        if n == "goal_pwm":
            p = self.get("pwm_limit")
            return (-p, p)
        return _STATIC_RANGES.get(n)

    def check_write(self, address: int, data: bytes) -> tuple[StatusError, list[tuple[Register, int]]]:
        """Validate a write of ``data`` at ``address``; returns the error and the register values."""
        end = address + len(data)
        if not data or end > TABLE_SIZE:
            return StatusError.ACCESS, []
        by_addr = self.emu.by_address
        values: list[tuple[Register, int]] = []
        a = address
        while a < end:
            r = by_addr.get(a)
            if r is None:
                return StatusError.ACCESS, []
            if r.address != a or a + r.size > end:
                return StatusError.DATA_LENGTH, []
            if not r.writable:
                return StatusError.ACCESS, []
            if r.eeprom and self.get("torque_enable") == 1:
                return StatusError.ACCESS, []
            raw = int.from_bytes(data[a - address : a - address + r.size], "little")
            value = to_signed(raw, r.size) if r.signed else raw
            rng = self._range(r)
            if isinstance(rng, frozenset):
                if value not in rng:
                    return StatusError.DATA_RANGE, []
            elif rng is not None and not rng[0] <= value <= rng[1]:
                return StatusError.DATA_RANGE, []
            values.append((r, value))
            a += r.size
        return StatusError.NONE, values

    def apply(self, values: list[tuple[Register, int]]) -> None:
        for r, value in values:
            if r.name == "torque_enable" and value == 1:
                if self.get("hardware_error_status") & self.get("shutdown"):
                    continue  # shut down: torque stays off until reboot
            self.set(r.name, value)

    def read(self, address: int, length: int) -> tuple[StatusError, bytes]:
        if length <= 0 or address + length > TABLE_SIZE:
            return StatusError.ACCESS, b""
        return StatusError.NONE, bytes(self.mem[address : address + length])

    def error_byte(self, err: StatusError | int) -> int:
        return int(err) | (ALERT if self.get("hardware_error_status") else 0)


_STATIC_RANGES: dict[str, tuple[int, int]] = {
    "id": (0, 252),
    "baud_rate": (0, 7),
    "return_delay_time": (0, 254),
    "drive_mode": (0, 13),
    "secondary_id": (0, 255),
    "protocol_type": (1, 2),
    "homing_offset": (-HOMING_OFFSET_RANGE, HOMING_OFFSET_RANGE),
    "moving_threshold": (0, 1023),
    "temperature_limit": (0, 100),
    "max_voltage_limit": (95, 160),
    "min_voltage_limit": (95, 160),
    "pwm_limit": (0, 885),
    "current_limit": (0, 1193),
    "acceleration_limit": (0, 32767),
    "velocity_limit": (0, 1023),
    "max_position_limit": (0, 4095),
    "min_position_limit": (0, 4095),
    "shutdown": (0, 255),
    "torque_enable": (0, 1),
    "led": (0, 1),
    "status_return_level": (0, 2),
    "velocity_i_gain": (0, 16383),
    "velocity_p_gain": (0, 16383),
    "position_d_gain": (0, 16383),
    "position_i_gain": (0, 16383),
    "position_p_gain": (0, 16383),
    "feedforward_2nd_gain": (0, 16383),
    "feedforward_1st_gain": (0, 16383),
    "profile_acceleration": (0, 32767),
    "profile_velocity": (0, 32767),
}


# -- the bus -------------------------------------------------------------------------------------


@dataclass
class EmulatorStats:
    rx_bytes: int = 0
    tx_bytes: int = 0
    packets: int = 0
    replies: int = 0
    crc_errors: int = 0
    corrupted: int = 0
    dropped: int = 0
    baud_mismatch: int = 0
    watchdog_trips: int = 0
    by_instruction: dict[str, int] = field(default_factory=dict)


@dataclass
class _Injection:
    count: int
    ids: frozenset[int] | None

    def take(self, dxl_id: int) -> bool:
        if self.count > 0 and (self.ids is None or dxl_id in self.ids):
            self.count -= 1
            return True
        return False


class BusEmulator:
    """Serve XM430s on a pty. Use as a context manager, or :meth:`start` / :meth:`stop`.

    Test API: :meth:`servo`, :meth:`get` / :meth:`set` (registers, no checks),
    :meth:`inject_fault`, :meth:`corrupt_replies`, :meth:`drop_replies`, :meth:`set_silent`,
    :attr:`stats`, :attr:`trips`. :meth:`handle_bytes` runs the protocol without a pty.
    ``on_watchdog`` is called with each :class:`WatchdogTrip` as it happens, in whichever thread
    advanced the model, with the emulator's lock held: keep it short (print a line).
    """

    def __init__(
        self,
        desc: RobotDescription | None = None,
        ids: Iterable[int] | None = None,
        *,
        link: str | os.PathLike[str] | None = None,
        baud: int | None = None,
        time_constant_s: float = DEFAULT_TIME_CONSTANT_S,
        return_delay_time: int = 0,
        boot_time_s: float = 0.0,
        check_baud: bool = True,
        clock: Callable[[], float] = time.monotonic,
        on_watchdog: Callable[[WatchdogTrip], None] | None = None,
    ) -> None:
        desc = desc or load_description()
        s = desc.servos
        self.desc = desc
        self.registers = control_table(desc)
        self.by_address: dict[int, Register] = {}
        for r in self.registers.values():
            for a in range(r.address, r.address + r.size):
                self.by_address[a] = r
        self.model = s.model
        self.baud = baud or s.baud
        self.ticks_per_turn = s.ticks_per_turn
        self.velocity_unit_rpm = s.velocity_unit_rpm
        self.nominal_voltage_units = round(desc.battery.nominal_v / s.voltage_unit_v)
        self.time_constant_s = time_constant_s
        self.return_delay_time = return_delay_time
        self.boot_time_s = boot_time_s
        self.check_baud = check_baud
        self.clock = clock
        self.on_watchdog = on_watchdog
        self.trips: list[WatchdogTrip] = []
        self.link = Path(link) if link is not None else None
        self._lock = threading.RLock()
        ids = sorted(set(ids)) if ids is not None else [j.id for j in s.joints]
        self.servos: dict[int, EmulatedServo] = {}
        for i in ids:
            if not 0 <= i <= 252:
                raise EmulatorError(f"servo id {i} is outside 0-252")
            self.servos[i] = EmulatedServo(i, self)
        # Servos of the description's position-mode joints (pan, tilt) rest at the centre of
        # their turn, which the driver takes as joint zero; the rest rest at tick 0.
        centred = {j.id for j in s.joints if j.mode == 3}
        for i in self.servos:
            if i in centred:
                self.set_shaft(i, s.ticks_per_turn / 2)
        self.stats = EmulatorStats()
        self._parser = PacketParser()
        self._corrupt: list[_Injection] = []
        self._drop: list[_Injection] = []
        self._last = clock()
        self._master = self._slave = -1
        self._wake_r = self._wake_w = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.port: str | None = None

    # -- lifecycle -----------------------------------------------------------------------------

    def start(self) -> BusEmulator:
        if self._thread is not None:
            return self
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        if self.link is not None:
            self._make_link()
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=f"dxl-emulator {self.port}", daemon=True)
        self._thread.start()
        return self

    def _make_link(self) -> None:
        assert self.link is not None and self.port is not None
        link = self.link
        if link.exists() and not link.is_symlink():
            raise EmulatorError(f"{link} exists and is not a symlink: not replacing it")
        tmp = link.with_name(f".{link.name}.{os.getpid()}.{id(self)}")
        tmp.unlink(missing_ok=True)
        os.symlink(self.port, tmp)
        os.replace(tmp, link)

    def stop(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass
            thread.join()
        for name in ("_master", "_slave", "_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, name, -1)
        if self.link is not None and self.link.is_symlink():
            try:
                if os.readlink(self.link) == self.port:
                    self.link.unlink()
            except OSError:
                pass

    def __enter__(self) -> BusEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def path(self) -> str:
        """What a client should open: the link if there is one, else the pty slave."""
        if self.link is not None:
            return str(self.link)
        if self.port is None:
            raise EmulatorError("emulator not started")
        return self.port

    # -- test API ------------------------------------------------------------------------------

    def servo(self, dxl_id: int) -> EmulatedServo:
        return self.servos[dxl_id]

    def get(self, dxl_id: int, name: str) -> int:
        with self._lock:
            self._advance(self.clock())
            return self.servos[dxl_id].get(name)

    def set(self, dxl_id: int, name: str, value: int) -> None:
        with self._lock:
            self.servos[dxl_id].set(name, value)

    def set_shaft(self, dxl_id: int, ticks: float) -> None:
        with self._lock:
            s = self.servos[dxl_id]
            s.shaft = float(ticks)
            s._refresh(0.0)

    def set_load_current(self, dxl_id: int, units: int) -> None:
        with self._lock:
            self.servos[dxl_id].load_current = int(units)

    def inject_fault(self, dxl_id: int, bits: HardwareError, *, persistent: bool = False) -> None:
        """Raise hardware error bits (overload, overheating, input voltage...) on a servo.

        A reboot clears them unless ``persistent``."""
        with self._lock:
            s = self.servos[dxl_id]
            if persistent:
                s.persistent |= bits
            s.raise_error(HardwareError(bits))

    def corrupt_replies(self, count: int = 1, ids: Iterable[int] | None = None) -> None:
        """Flip a CRC byte of the next ``count`` replies (from ``ids``, or any)."""
        with self._lock:
            self._corrupt.append(_Injection(count, frozenset(ids) if ids is not None else None))

    def drop_replies(self, count: int = 1, ids: Iterable[int] | None = None) -> None:
        with self._lock:
            self._drop.append(_Injection(count, frozenset(ids) if ids is not None else None))

    def set_silent(self, dxl_id: int, silent: bool = True) -> None:
        """Make a servo never reply (it still obeys writes it hears)."""
        with self._lock:
            self.servos[dxl_id].silent = silent

    # -- the protocol (no pty needed) ----------------------------------------------------------

    def _advance(self, now: float) -> None:
        """Move every servo on to ``now``; a Bus Watchdog expiring on the way stops it at that instant."""
        if now <= self._last:
            return
        for s in self.servos.values():
            t = self._last
            deadline = s.watchdog_deadline()
            if deadline is not None and deadline <= now:
                t_trip = max(deadline, t)
                s.advance(t_trip - t)
                self._trip(s.expire_watchdog(t_trip))
                t = t_trip
            s.advance(now - t)
        self._last = now

    def _trip(self, trip: WatchdogTrip) -> None:
        self.stats.watchdog_trips += 1
        self.trips.append(trip)
        if self.on_watchdog is not None:
            self.on_watchdog(trip)

    def _next_deadline(self) -> float | None:
        with self._lock:
            deadlines = [d for s in self.servos.values() if (d := s.watchdog_deadline()) is not None]
        return min(deadlines, default=None)

    def handle_bytes(self, data: bytes, now: float | None = None) -> list[tuple[float, bytes]]:
        """Feed received bytes; return the replies as (delay before sending, bytes)."""
        now = self.clock() if now is None else now
        with self._lock:
            self.stats.rx_bytes += len(data)
            out: list[tuple[float, bytes]] = []
            for item in self._parser.feed(data, now):
                self._advance(now)
                if isinstance(item, CorruptPacket):
                    self.stats.crc_errors += 1
                    s = self.servos.get(item.id)
                    if s is not None and self._answers(s, now):
                        self._reply(out, s, StatusError.CRC)
                    continue
                if item.is_status:
                    continue  # another device's status (or our own echo): not for us
                self.stats.packets += 1
                try:
                    key = Instruction(item.instruction).name
                except ValueError:
                    key = hex(item.instruction)
                self.stats.by_instruction[key] = self.stats.by_instruction.get(key, 0) + 1
                self._dispatch(item, now, out)
            return out

    def _answers(self, s: EmulatedServo, now: float) -> bool:
        """Listening (not rebooting); whether it replies is :meth:`_reply`'s business."""
        return now >= s.boot_until

    def _reply(self, out: list[tuple[float, bytes]], s: EmulatedServo, err: StatusError | int, params: bytes = b"") -> None:
        if s.silent:
            return
        for inj in self._drop:
            if inj.take(s.id):
                self.stats.dropped += 1
                return
        pkt = bytearray(encode_status(s.id, s.error_byte(err), params))
        for inj in self._corrupt:
            if inj.take(s.id):
                pkt[-1] ^= 0xFF
                self.stats.corrupted += 1
                break
        self._drop = [i for i in self._drop if i.count > 0]
        self._corrupt = [i for i in self._corrupt if i.count > 0]
        self.stats.replies += 1
        out.append((s.get("return_delay_time") * RETURN_DELAY_UNIT_S, bytes(pkt)))

    def _targets(self, packet_id: int, now: float) -> list[EmulatedServo]:
        """The listening servos a packet to ``packet_id`` is for; it feeds their Bus Watchdogs."""
        if packet_id != BROADCAST_ID:
            s = self._member(packet_id, now)
            return [s] if s is not None else []
        targets = [s for s in self.servos.values() if self._answers(s, now)]
        for s in targets:
            s.last_instruction = now
        return targets

    def _member(self, dxl_id: int, now: float) -> EmulatedServo | None:
        """The listening servo a sync/bulk entry (or a unicast packet) names; it feeds its Bus Watchdog."""
        s = self.servos.get(dxl_id)
        if s is None or not self._answers(s, now):
            return None
        s.last_instruction = now
        return s

    def _dispatch(self, p: Packet, now: float, out: list[tuple[float, bytes]]) -> None:
        inst = p.instruction
        bcast = p.id == BROADCAST_ID
        params = p.params
        if inst == Instruction.PING:
            for s in self._targets(p.id, now):
                self._reply(out, s, StatusError.NONE, struct.pack("<HB", s.get("model_number"), s.get("firmware_version")))
        elif inst == Instruction.READ:
            for s in self._targets(p.id, now) if not bcast else []:
                if s.get("status_return_level") < 1:
                    continue
                if len(params) != 4:
                    self._reply(out, s, StatusError.DATA_LENGTH)
                    continue
                addr, length = struct.unpack("<HH", params)
                err, data = s.read(addr, length)
                self._reply(out, s, err, data)
        elif inst in (Instruction.WRITE, Instruction.REG_WRITE):
            for s in self._targets(p.id, now):
                if len(params) < 3:
                    err = StatusError.DATA_LENGTH
                else:
                    addr = params[0] | (params[1] << 8)
                    err, values = s.check_write(addr, params[2:])
                    if err == StatusError.NONE:
                        if inst == Instruction.WRITE:
                            s.apply(values)
                        else:
                            s.pending = (addr, bytes(params[2:]))
                            s.set("registered_instruction", 1)
                if not bcast and s.get("status_return_level") >= 2:
                    self._reply(out, s, err)
        elif inst == Instruction.ACTION:
            for s in self._targets(p.id, now):
                if s.pending is not None:
                    addr, data = s.pending
                    err, values = s.check_write(addr, data)
                    if err == StatusError.NONE:
                        s.apply(values)
                    s.pending = None
                    s.set("registered_instruction", 0)
                if not bcast and s.get("status_return_level") >= 2:
                    self._reply(out, s, StatusError.NONE)
        elif inst == Instruction.REBOOT:
            for s in self._targets(p.id, now) if not bcast else []:
                if s.get("status_return_level") >= 2:
                    self._reply(out, s, StatusError.NONE)
                s.reboot(now)
        elif inst == Instruction.SYNC_READ and bcast:
            if len(params) < 5:
                return
            addr, length = struct.unpack("<HH", params[:4])
            for dxl_id in params[4:]:
                s = self._member(dxl_id, now)
                if s is None or s.get("status_return_level") < 1:
                    continue
                err, data = s.read(addr, length)
                self._reply(out, s, err, data)
        elif inst == Instruction.SYNC_WRITE and bcast:
            if len(params) < 4:
                return
            addr, length = struct.unpack("<HH", params[:4])
            body = params[4:]
            step = length + 1
            if length == 0 or len(body) % step:
                return
            for k in range(0, len(body), step):
                s = self._member(body[k], now)
                if s is None:
                    continue
                err, values = s.check_write(addr, body[k + 1 : k + step])
                if err == StatusError.NONE:
                    s.apply(values)
        elif inst == Instruction.BULK_READ and bcast:
            if len(params) % 5:
                return
            for k in range(0, len(params), 5):
                dxl_id, addr, length = struct.unpack("<BHH", params[k : k + 5])
                s = self._member(dxl_id, now)
                if s is None or s.get("status_return_level") < 1:
                    continue
                err, data = s.read(addr, length)
                self._reply(out, s, err, data)
        elif inst == Instruction.BULK_WRITE and bcast:
            k = 0
            while k + 5 <= len(params):
                dxl_id, addr, length = struct.unpack("<BHH", params[k : k + 5])
                chunk = params[k + 5 : k + 5 + length]
                k += 5 + length
                s = self._member(dxl_id, now) if len(chunk) == length else None
                if s is None:
                    continue
                err, values = s.check_write(addr, chunk)
                if err == StatusError.NONE:
                    s.apply(values)
        else:
            # factory reset, clear, fast sync/bulk read and anything unknown: not emulated
            for s in self._targets(p.id, now) if not bcast else []:
                self._reply(out, s, StatusError.INSTRUCTION)

    # -- the pty thread ------------------------------------------------------------------------

    def _baud_ok(self) -> bool:
        if not self.check_baud:
            return True
        want = getattr(termios, f"B{self.baud}", None)
        try:
            have = termios.tcgetattr(self._slave)[5]
        except termios.error:
            return True
        if want is None or have == getattr(termios, "BOTHER", -1):
            return True
        return have == want

    def _wait_s(self, poll_s: float) -> float:
        """How long the pty thread may sleep: until the poll interval or the next watchdog expiry."""
        deadline = self._next_deadline()
        return poll_s if deadline is None else min(poll_s, max(0.0, deadline - self.clock()))

    def _serve(self) -> None:
        poll_s = self._parser.stale_s
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [], self._wait_s(poll_s))
            except (OSError, ValueError):
                return
            if self._wake_r in ready:
                return
            if self._master not in ready:
                with self._lock:  # quiet bus: time still passes, and watchdogs expire
                    now = self.clock()
                    self._advance(now)
                    self._parser.feed(b"", now)
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EINTR):
                    continue
                if exc.errno == errno.EIO:  # no slave open: cannot happen while we hold one
                    time.sleep(poll_s)
                    continue
                return
            if not self._baud_ok():
                with self._lock:
                    self.stats.baud_mismatch += 1
                    self.stats.rx_bytes += len(data)
                continue
            try:
                replies = self.handle_bytes(data)
            except Exception as exc:  # a bug here must not silently kill the bus
                print(f"servo emulator: dropped {len(data)} bytes: {exc!r}", file=sys.stderr)
                continue
            for delay, reply in replies:
                if delay > 0:
                    time.sleep(delay)
                try:
                    os.write(self._master, reply)
                except OSError:
                    return
                with self._lock:
                    self.stats.tx_bytes += len(reply)


def parse_ids(text: str) -> list[int]:
    """``"1-8"``, ``"1,2,5-8"`` -> sorted unique IDs; ValueError with a one-line message."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValueError(f"bad id list {text!r}: expected e.g. 1-8 or 1,2,5-8") from None
        if a > b or a < 0 or b > 252:
            raise ValueError(f"bad id range {part!r}: ids are 0-252, low to high")
        ids.update(range(a, b + 1))
    if not ids:
        raise ValueError(f"bad id list {text!r}: no ids")
    return sorted(ids)
