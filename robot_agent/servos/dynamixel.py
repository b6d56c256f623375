"""The real servo bus: XM430-W350-T servos on a Protocol 2.0 bus, through the dynamixel-sdk.

One control cycle is one sync read of the contiguous block Present Current .. Present Temperature
(current, velocity, position, input voltage, temperature of every servo), plus one sync write of
Goal Velocity (wheels) and one of Goal Position (legs, pan, tilt). Hardware Error Status is read
(sync read, only of those servos) when a status packet carries the Alert bit, which every XM430
status packet does while its Hardware Error Status is non-zero; it is also read when connecting.

Every number comes from the robot description: control table addresses and sizes, units and
gearing, IDs and operating modes, the baud rate, ``max_retries`` and ``timeout_ms``.

The servos' own Bus Watchdog (98) is the last line of safety: each servo is armed to stop by
itself ``control.watchdog_s`` after the last instruction packet it got (15 x 20 ms for 0.3 s), so
the robot stops even when this process dies or hangs. Configuring a servo (connect, reconnect,
reboot, a servo coming back) first writes 0 to it (clearing an expiry left by a controller that
died: until then the servo refuses goals), then sets hold goals, then arms it (on connect, all of
them once every servo is configured, so none waits on the others' set-up). The read cycle does
not carry register 98; it is read (one 1-byte sync read of the servos in the cycle) when this
driver itself was silent on the bus for ``WATCHDOG_ALARM_FRACTION`` of the armed time (the process
stalled), and every ``WATCHDOG_CHECK_INTERVAL_S`` regardless. A servo found expired is cleared,
given hold goals and re-armed; it counts in ``counters["watchdog_trips"]`` (one per servo), and
each such finding is one line from :meth:`DynamixelBus.take_events`. Goals in the same
:meth:`write_goals` call are not sent to it (reported in ``skipped``), so it holds until the next.
Closing the driver leaves the watchdog armed: the servos stop ``watchdog_s`` after its last packet.

Faults:
- a servo that reports a hardware error is torqued off and reported (``ServoFault.HARDWARE_ERROR``);
  it takes no goals and no torque until :meth:`DynamixelBus.reboot`;
- a servo that stops answering (after the bounded retries) is ``NO_REPLY`` and is left out of the
  cycle; it is probed again every ``reconnect_interval_s`` and comes back (torque as it reports it);
- a lost bus (port error, or no servo answers) is ``BusStatus.LOST``: zero wheel velocities are
  attempted, the port is closed and reopened every ``reconnect_interval_s``; the calls never raise
  for it. On reconnect, wheel goals are zeroed and position goals set to the present positions.

About the SDK's :class:`PortHandler`: it opens a pty at 1 Mbps without trouble (pyserial sets a
standard termios rate; any rate outside the SDK's own list is refused by the SDK, not the port).
It is subclassed here for three reasons only: its status timeout is a hard-coded 16 ms "latency
timer" x 2 + 2 ms (the description's ``timeout_ms`` is used instead, plus the packet's wire time),
its reads spin on a zero-timeout ``read`` (here they wait in ``select`` until data or the deadline),
and the byte counters the benchmark needs.
"""

from __future__ import annotations

import math
import select
import termios
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace

import serial
from dynamixel_sdk import (
    COMM_PORT_BUSY,
    COMM_RX_CORRUPT,
    COMM_SUCCESS,
    COMM_TX_FAIL,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from dynamixel_sdk.protocol2_packet_handler import PKT_ERROR, PKT_ID, PKT_LENGTH_H, PKT_LENGTH_L, PKT_PARAMETER0

from robot_agent.description import DescriptionError, RobotDescription
from robot_agent.servos.bus import (
    BusHealth,
    BusStatus,
    BusUrlError,
    Clamp,
    CommandResult,
    GoalsArg,
    JointSpec,
    OperatingMode,
    ServoBus,
    ServoCommandError,
    ServoFault,
    ServoHealth,
    ServoState,
    ServoTimeoutError,
    WriteResult,
)
from robot_agent.servos.protocol import (
    ALERT,
    BUS_WATCHDOG_EXPIRED,
    BUS_WATCHDOG_UNIT_S,
    PREFIX_LEN,
    STATUS_OVERHEAD,
    STUFF_PATTERN,
    HardwareError,
    StatusError,
)
from robot_agent.servos.units import JointConversion, ServoUnits, bus_watchdog_units, to_signed, to_unsigned

# In the SDK's status packets the error byte is parameter 0 and the data follow it; LEN counts
# the instruction, the error byte and the CRC besides the data.
_PKT_DATA = PKT_PARAMETER0 + 1
_STATUS_LEN_EXTRA = STATUS_OVERHEAD - PREFIX_LEN
_SIGNED = frozenset({
    "present_current", "present_velocity", "present_position", "goal_velocity", "goal_position", "homing_offset",
    "bus_watchdog",
})
# A silence of ours on the bus this long, as a fraction of the armed Bus Watchdog time, prompts a
# check of register 98: a check is one small read, a missed expiry refuses goals until the next.
WATCHDOG_ALARM_FRACTION = 0.5
# Register 98 is read at least this often (s) anyway, as a backstop (about 1 Hz: ~120 bytes/s).
WATCHDOG_CHECK_INTERVAL_S = 1.0
PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, serial.SerialException, termios.error)


class _PortGone(Exception):
    pass


class TimedPortHandler(PortHandler):
    """The SDK port with the description's status timeout, a waiting read, byte counters, and the
    silences between the instruction packets it sent (what the servos' Bus Watchdogs see)."""

    def __init__(self, port_name: str, timeout_ms: float) -> None:
        super().__init__(port_name)
        self.timeout_ms = timeout_ms
        self.tx_bytes = 0
        self.rx_bytes = 0
        self.last_tx_s = time.monotonic()  # when the last packet was sent (time.monotonic)
        self.longest_gap_s = 0.0  # the longest silence between two packets; the driver resets it

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - SDK name
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.timeout_ms

    def writePort(self, packet):  # noqa: N802, ANN001, ANN201 - SDK signature
        now = time.monotonic()
        self.longest_gap_s = max(self.longest_gap_s, now - self.last_tx_s)
        self.last_tx_s = now
        n = self.ser.write(bytes(packet))
        self.tx_bytes += n or 0
        return n

    def readPort(self, length: int):  # noqa: N802, ANN201 - SDK signature
        remaining_ms = self.packet_timeout - self.getTimeSinceStart()
        if remaining_ms > 0 and not self.ser.in_waiting:
            select.select([self.ser.fileno()], [], [], remaining_ms / 1000.0)
        data = self.ser.read(length)
        self.rx_bytes += len(data)
        return data

    def closePort(self) -> None:  # noqa: N802 - SDK name
        if self.ser is not None:
            self.ser.close()
        self.is_open = False


@dataclass
class _Servo:
    spec: JointSpec
    conv: JointConversion
    velocity_limit: int  # register units the driver sets
    fault: ServoFault = ServoFault.NO_REPLY
    message: str = "not connected"
    hardware_error: HardwareError = HardwareError.NONE
    torque: bool = False
    state: ServoState | None = None


class DynamixelBus(ServoBus):
    """XM430 servos through the dynamixel-sdk. See the module docstring for the behaviour."""

    def __init__(
        self,
        desc: RobotDescription,
        port: str,
        baud: int | None = None,
        *,
        homing: Mapping[str, int] | None = None,
        reconnect_interval_s: float | None = None,
        connect: bool = True,
        strict: bool = False,
    ) -> None:
        super().__init__(desc)
        s = desc.servos
        self.port_name = port
        self.baud = baud or s.baud
        if PortHandler(port).getCFlagBaud(self.baud) <= 0:
            raise BusUrlError(f"baud {self.baud} is not a rate the Dynamixel SDK can set")
        self.url = f"dynamixel:{port}?baud={self.baud}"
        self.max_retries = s.max_retries
        self.timeout_ms = s.timeout_ms
        self.model_number = s.model_number
        self.ct = dict(s.control_table)
        self.units = ServoUnits.from_description(desc)
        self.reconnect_interval_s = desc.control.watchdog_s if reconnect_interval_s is None else reconnect_interval_s
        try:
            self.watchdog_units = bus_watchdog_units(desc.control.watchdog_s)
        except ValueError as exc:
            raise DescriptionError(f"control.watchdog_s: {exc}") from None
        self.watchdog_s = self.watchdog_units * BUS_WATCHDOG_UNIT_S  # as armed in the servos
        self._next_watchdog_check = 0.0
        self._events: list[str] = []
        homing = dict(homing or {})
        unknown = set(homing) - set(self.specs)
        if unknown:
            raise ValueError(f"homing offsets for unknown joints: {sorted(unknown)}")
        self._servos: dict[str, _Servo] = {}
        for name, spec in self.specs.items():
            centre = self.units.ticks_per_turn // 2 if spec.mode == OperatingMode.POSITION else 0
            conv = JointConversion(self.units, spec.gear, centre + int(homing.get(name, 0)))
            self._servos[name] = _Servo(spec, conv, conv.joint_rate_limit_units(spec.rate_limit))
        self._by_id = {sv.spec.id: sv for sv in self._servos.values()}
        self._ph = PacketHandler(s.protocol)
        self._port: TimedPortHandler | None = None
        self._status = BusStatus.LOST
        self._message = "not connected"
        self._next_attempt = 0.0
        self._alerts: set[int] = set()
        self._ever_connected = False
        self.counters = {
            "cycles": 0, "retries": 0, "crc_errors": 0, "timeouts": 0, "losses": 0, "reconnects": 0,
            "clamps": 0, "tx_bytes": 0, "rx_bytes": 0, "watchdog_trips": 0,
        }
        # the state block: Present Current .. Present Temperature, one contiguous read
        first = self.ct["present_current"][0]
        last_addr, last_size = self.ct["present_temperature"]
        self._block = (first, last_addr + last_size - first)
        for name in ("present_velocity", "present_position", "present_input_voltage"):
            addr, size = self.ct[name]
            if not (first <= addr and addr + size <= first + self._block[1]):
                raise DescriptionError(f"servos.control_table.{name} lies outside the present_current..present_temperature block")
        if connect:
            self.connect(strict=strict)

    # -- low level -----------------------------------------------------------------------------

    def _field(self, data: bytes, name: str, base: int) -> int:
        addr, size = self.ct[name]
        raw = int.from_bytes(data[addr - base : addr - base + size], "little")
        return to_signed(raw, size) if name in _SIGNED else raw

    def _encode(self, name: str, value: int) -> list[int]:
        size = self.ct[name][1]
        return list(to_unsigned(int(value), size).to_bytes(size, "little"))

    def _who(self, sv: _Servo) -> str:
        return f"servo {sv.spec.name!r} (id {sv.spec.id})"

    def _txrx(self, sv: _Servo, what: str, fn, *args):  # noqa: ANN001, ANN202
        """One SDK request/response with bounded retries; returns the value (if any)."""
        if self._port is None:
            raise _PortGone("port closed")
        last = COMM_SUCCESS
        attempts = self.max_retries + 1
        for attempt in range(attempts):
            if attempt:
                self.counters["retries"] += 1
            out = fn(self._port, sv.spec.id, *args)
            result, error = out[-2], out[-1]
            if result == COMM_SUCCESS:
                if error & ALERT:
                    self._alerts.add(sv.spec.id)
                code = error & ~ALERT
                if code:
                    name = StatusError(code).name.lower().replace("_", " ") if code <= StatusError.ACCESS else hex(code)
                    raise ServoCommandError(f"{self._who(sv)}: {what} refused with a {name} error")
                return out[0] if len(out) == 3 else None
            if result in (COMM_TX_FAIL, COMM_PORT_BUSY):
                raise _PortGone(f"{what}: {self._ph.getTxRxResult(result)} on {self.port_name}")
            self.counters["crc_errors" if result == COMM_RX_CORRUPT else "timeouts"] += 1
            last = result
        raise ServoTimeoutError(
            f"{self._who(sv)} did not answer {what} within {self.timeout_ms:g} ms "
            f"({attempts} attempts; last: {self._ph.getTxRxResult(last).split('] ')[-1]})"
        )

    def _read(self, sv: _Servo, name: str) -> int:
        addr, size = self.ct[name]
        fn = {1: self._ph.read1ByteTxRx, 2: self._ph.read2ByteTxRx, 4: self._ph.read4ByteTxRx}[size]
        raw = self._txrx(sv, f"read of {name}", fn, addr)
        return to_signed(raw, size) if name in _SIGNED else raw

    def _write(self, sv: _Servo, name: str, value: int) -> None:
        addr, size = self.ct[name]
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}[size]
        raw = to_unsigned(int(value), size)
        if STUFF_PATTERN in addr.to_bytes(2, "little") + raw.to_bytes(size, "little"):
            raise ServoCommandError(f"{self._who(sv)}: write of {name}={value} would need byte stuffing the SDK omits; not sent")
        self._txrx(sv, f"write of {name}", fn, addr, raw)

    def _sync_read(self, name_or_block: str | tuple[int, int], servos: list[_Servo], attempts: int | None = None) -> dict[int, tuple[bytes, int]]:
        """Sync read with bounded retries of the servos that did not answer (or answered corrupt)."""
        addr, length = self.ct[name_or_block] if isinstance(name_or_block, str) else name_or_block
        port = self._port
        if port is None:
            raise _PortGone("port closed")
        order = [sv.spec.id for sv in servos]
        pending = set(order)
        got: dict[int, tuple[bytes, int]] = {}
        attempts = self.max_retries + 1 if attempts is None else attempts
        for attempt in range(attempts):
            if not pending:
                break
            if attempt:
                self.counters["retries"] += 1
            ids = [i for i in order if i in pending]
            res = self._ph.syncReadTx(port, addr, length, ids, len(ids), False)
            if res != COMM_SUCCESS:
                raise _PortGone(f"sync read could not be sent on {self.port_name} ({self._ph.getTxRxResult(res)})")
            for _ in ids:
                port.setPacketTimeout(length + STATUS_OVERHEAD)
                rx, r = self._ph.rxPacket(port, False)
                if r == COMM_RX_CORRUPT:
                    self.counters["crc_errors"] += 1
                    continue
                if r != COMM_SUCCESS:
                    self.counters["timeouts"] += 1
                    break  # nothing more is coming for this request
                dxl_id = rx[PKT_ID]
                if dxl_id not in pending:
                    continue
                n = (rx[PKT_LENGTH_L] | (rx[PKT_LENGTH_H] << 8)) - _STATUS_LEN_EXTRA
                error = rx[PKT_ERROR]
                if error & ALERT:
                    self._alerts.add(dxl_id)
                if n != length or error & ~ALERT:
                    continue  # an error status: retry it
                got[dxl_id] = (bytes(rx[_PKT_DATA : _PKT_DATA + length]), error)
                pending.discard(dxl_id)
        return got

    def _sync_write(self, name: str, values: dict[int, int]) -> None:
        if not values:
            return
        if self._port is None:
            raise _PortGone("port closed")
        addr, size = self.ct[name]
        group = GroupSyncWrite(self._port, self._ph, addr, size)
        body = bytearray(to_unsigned(addr, 2).to_bytes(2, "little") + to_unsigned(size, 2).to_bytes(2, "little"))
        for dxl_id, v in values.items():
            data = self._encode(name, v)
            body += bytes([dxl_id, *data])
            group.addParam(dxl_id, data)
        if STUFF_PATTERN in body:
            # dynamixel-sdk 4.1 sends instruction packets unstuffed; never put a header on the bus
            who = ", ".join(f"id {i}={v}" for i, v in values.items())
            raise ServoCommandError(f"sync write of {name} ({who}) would need byte stuffing the SDK omits; not sent")
        res = group.txPacket()
        if res != COMM_SUCCESS:
            raise _PortGone(f"sync write of {name} failed on {self.port_name} ({self._ph.getTxRxResult(res)})")

    # -- connection ----------------------------------------------------------------------------

    def _open_port(self) -> None:
        self._close_port()
        port = TimedPortHandler(self.port_name, self.timeout_ms)
        try:
            port.baudrate = self.baud
            if not port.setBaudRate(self.baud):
                raise BusUrlError(f"baud {self.baud} is not a rate the Dynamixel SDK can set")
        except PORT_ERRORS as exc:
            port.closePort()
            raise _PortGone(f"cannot open {self.port_name}: {exc}") from None
        self._port = port

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            self.counters["tx_bytes"] += port.tx_bytes
            self.counters["rx_bytes"] += port.rx_bytes
            try:
                port.closePort()
            except PORT_ERRORS:
                pass

    def connect(self, strict: bool = False) -> bool:
        """(Re)open the port, find every servo and configure it (mode, velocity limit, hold goals,
        Bus Watchdog armed).

        Servos that do not answer are ``NO_REPLY``; with ``strict`` the first of them raises
        :class:`ServoTimeoutError`. Returns whether the bus is up."""
        with self._lock:
            was_lost = self._status == BusStatus.LOST and self._ever_connected
            try:
                self._open_port()
                servos = list(self._servos.values())
                models = self._sync_read("model_number", servos)
                if not models:
                    raise _PortGone(f"no servo answered on {self.port_name} at {self.baud} baud")
                for sv in servos:
                    if sv.spec.id not in models:
                        self._mark(sv, ServoFault.NO_REPLY, self._no_reply_message(sv, "the model number query"))
                        continue
                    model = self._field(models[sv.spec.id][0], "model_number", self.ct["model_number"][0])
                    if model != self.model_number:
                        self._mark(sv, ServoFault.WRONG_MODEL, f"{self._who(sv)} is model {model}, expected {self.model_number}")
                        continue
                    self._configure(sv, arm=False)
                # armed last, together: configuring the rest may take longer than the watchdog allows
                for sv in servos:
                    if sv.fault == ServoFault.OK:
                        self._guarded(sv, self._arm)
            except _PortGone as exc:
                self._lose(str(exc))
                return False
            except PORT_ERRORS as exc:
                self._lose(f"port {self.port_name} failed: {exc}")
                return False
            self._status = BusStatus.OK
            self._message = ""
            self._ever_connected = True
            self._next_attempt = time.monotonic() + self.reconnect_interval_s  # next NO_REPLY probe
            self._next_watchdog_check = time.monotonic() + WATCHDOG_CHECK_INTERVAL_S
            if was_lost:
                self.counters["reconnects"] += 1
            if strict:
                for sv in self._servos.values():
                    if sv.fault == ServoFault.NO_REPLY:
                        raise ServoTimeoutError(sv.message)
            return True

    def _no_reply_message(self, sv: _Servo, what: str) -> str:
        return (
            f"{self._who(sv)} did not answer {what} within {self.timeout_ms:g} ms "
            f"({self.max_retries + 1} attempts)"
        )

    def _mark(self, sv: _Servo, fault: ServoFault, message: str) -> None:
        sv.fault = fault
        sv.message = message

    def _configure(self, sv: _Servo, arm: bool = True) -> None:
        """Bring one answering servo to the description's configuration; goals set to hold, Bus
        Watchdog cleared and (if ``arm``) armed."""
        try:
            hw = HardwareError(self._read(sv, "hardware_error_status"))
            torque = self._read(sv, "torque_enable") == 1
            mode = self._read(sv, "operating_mode")
            vlim = self._read(sv, "velocity_limit")
            if mode != sv.spec.mode or vlim != sv.velocity_limit:
                if torque:  # EEPROM area: writable only with torque off
                    self._write(sv, "torque_enable", 0)
                    torque = False
                if mode != sv.spec.mode:
                    self._write(sv, "operating_mode", int(sv.spec.mode))
                if vlim != sv.velocity_limit:
                    self._write(sv, "velocity_limit", sv.velocity_limit)
            self._restart_watchdog(sv, arm)
        except ServoTimeoutError as exc:
            self._mark(sv, ServoFault.NO_REPLY, str(exc))
            return
        except ServoCommandError as exc:
            self._mark(sv, ServoFault.CONFIG_ERROR, str(exc))
            return
        sv.torque = torque
        sv.hardware_error = HardwareError.NONE
        self._mark(sv, ServoFault.OK, "")
        if hw:
            self._hardware_fault(sv, hw)

    def _hold(self, sv: _Servo) -> None:
        """Goals that keep a servo where it is: a wheel at rest, a position servo where it is now."""
        if sv.spec.is_velocity:
            self._write(sv, "goal_velocity", 0)
        else:
            self._write(sv, "goal_position", self._read(sv, "present_position"))

    def _restart_watchdog(self, sv: _Servo, arm: bool = True) -> None:
        """Clear the Bus Watchdog as the e-manual says (0: goals are refused until then), hold, arm it."""
        self._write(sv, "bus_watchdog", 0)
        self._hold(sv)
        if arm:
            self._arm(sv)

    def _arm(self, sv: _Servo) -> None:
        self._write(sv, "bus_watchdog", self.watchdog_units)

    def _guarded(self, sv: _Servo, step: Callable[[_Servo], None]) -> None:
        """Run one step on a configured servo; a timeout or a refusal marks it (NO_REPLY, CONFIG_ERROR)."""
        try:
            step(sv)
        except ServoTimeoutError as exc:
            self._mark(sv, ServoFault.NO_REPLY, str(exc))
        except ServoCommandError as exc:
            self._mark(sv, ServoFault.CONFIG_ERROR, str(exc))

    def _watch(self) -> set[str]:
        """Read Bus Watchdog of the servos in the cycle if we fell silent for long or the backstop
        interval passed; bring back the expired ones. Returns their names."""
        port = self._port
        if port is None:
            raise _PortGone("port closed")
        now = time.monotonic()
        silence = max(port.longest_gap_s, now - port.last_tx_s)
        if silence < WATCHDOG_ALARM_FRACTION * self.watchdog_s and now < self._next_watchdog_check:
            return set()
        self._next_watchdog_check = now + WATCHDOG_CHECK_INTERVAL_S
        watched = [sv for sv in self._servos.values() if sv.fault == ServoFault.OK]
        got = self._sync_read("bus_watchdog", watched) if watched else {}
        port.longest_gap_s = 0.0  # after the check's own packet, which ended the silence
        base = self.ct["bus_watchdog"][0]
        expired = [
            sv for sv in watched
            if sv.spec.id in got and self._field(got[sv.spec.id][0], "bus_watchdog", base) == BUS_WATCHDOG_EXPIRED
        ]
        for sv in expired:
            self._guarded(sv, self._restart_watchdog)
        if expired:
            self.counters["watchdog_trips"] += len(expired)
            names = ", ".join(f"{sv.spec.name} (id {sv.spec.id})" for sv in expired)
            self._events.append(
                f"servo bus watchdog expired on {names}: stopped by itself after {self.watchdog_s * 1000:.0f} ms "
                f"without an instruction packet (this driver's longest silence: {silence * 1000:.0f} ms); "
                "cleared and re-armed, holding"
            )
        return {sv.spec.name for sv in expired}

    def take_events(self) -> list[str]:
        """The one-line events (Bus Watchdog expiries found) since the last call, oldest first."""
        with self._lock:
            events, self._events = self._events, []
            return events

    def _hardware_fault(self, sv: _Servo, bits: HardwareError) -> None:
        sv.hardware_error = bits
        msg = f"{self._who(sv)}: hardware error ({bits.describe()}); torque off until reboot"
        try:
            self._write(sv, "torque_enable", 0)
            sv.torque = False
        except (ServoTimeoutError, ServoCommandError) as exc:
            msg += f" (torque off not confirmed: {exc})"
        self._mark(sv, ServoFault.HARDWARE_ERROR, msg)

    def _check_alerts(self) -> None:
        """Read Hardware Error Status of servos whose status packets carried the Alert bit."""
        ids, self._alerts = self._alerts, set()
        todo = [self._by_id[i] for i in sorted(ids) if i in self._by_id and self._by_id[i].fault == ServoFault.OK]
        if not todo:
            return
        got = self._sync_read("hardware_error_status", todo)
        for sv in todo:
            if sv.spec.id in got:
                bits = HardwareError(got[sv.spec.id][0][0])
                if bits:
                    self._hardware_fault(sv, bits)

    def _lose(self, reason: str) -> None:
        """The bus is gone: attempt the safe state, close, and schedule a reconnect."""
        if self._status in (BusStatus.OK, BusStatus.DEGRADED):
            self.counters["losses"] += 1
        if self._port is not None:
            wheels = {sv.spec.id: 0 for sv in self._servos.values() if sv.spec.is_velocity}
            try:
                self._sync_write("goal_velocity", wheels)
            except (_PortGone, ServoCommandError, *PORT_ERRORS):
                pass
        self._close_port()
        self._status = BusStatus.LOST
        self._message = f"{reason}; wheel stop attempted, reconnecting every {self.reconnect_interval_s:g} s"
        self._next_attempt = time.monotonic() + self.reconnect_interval_s

    def _maybe_reconnect(self) -> bool:
        if self._status == BusStatus.CLOSED:
            return False
        if self._status != BusStatus.LOST:
            return True
        now = time.monotonic()
        if now < self._next_attempt:
            return False
        return self.connect()

    def _reprobe(self) -> None:
        """Give NO_REPLY servos one chance per interval to answer again."""
        now = time.monotonic()
        if now < self._next_attempt:
            return
        self._next_attempt = now + self.reconnect_interval_s
        silent = [sv for sv in self._servos.values() if sv.fault == ServoFault.NO_REPLY]
        if not silent:
            return
        got = self._sync_read("model_number", silent, attempts=1)
        for sv in silent:
            if sv.spec.id in got:
                self._configure(sv)

    # -- the interface -------------------------------------------------------------------------

    def _stale_states(self, fault: ServoFault | None = None) -> dict[str, ServoState]:
        out = {}
        now = time.monotonic()
        for name, sv in self._servos.items():
            prev = sv.state or ServoState(
                name, sv.spec.id, math.nan, math.nan, math.nan, math.nan, math.nan,
                sv.hardware_error, sv.torque, sv.fault, False, now,
            )
            out[name] = replace(prev, fault=fault or sv.fault, fresh=False, hardware_error=sv.hardware_error, torque=sv.torque)
        return out

    def read_all(self) -> dict[str, ServoState]:
        with self._lock:
            if not self._maybe_reconnect():
                return self._stale_states(ServoFault.BUS_LOST if self._status == BusStatus.LOST else None)
            try:
                self._reprobe()
                self._watch()
                active = [sv for sv in self._servos.values() if sv.fault in (ServoFault.OK, ServoFault.HARDWARE_ERROR)]
                got = self._sync_read(self._block, active) if active else {}
                if active and not got:
                    raise _PortGone(f"no servo answered on {self.port_name}")
                now = time.monotonic()
                base = self._block[0]
                fresh: set[int] = set()
                for sv in active:
                    if sv.spec.id not in got:
                        self._mark(sv, ServoFault.NO_REPLY, self._no_reply_message(sv, "the state read"))
                        continue
                    data = got[sv.spec.id][0]
                    fresh.add(sv.spec.id)
                    c = sv.conv
                    sv.state = ServoState(
                        sv.spec.name,
                        sv.spec.id,
                        c.ticks_to_joint(self._field(data, "present_position", base)),
                        c.velocity_to_joint_rate(self._field(data, "present_velocity", base)),
                        self.units.current_to_amps(self._field(data, "present_current", base)),
                        self.units.voltage_to_volts(self._field(data, "present_input_voltage", base)),
                        float(self._field(data, "present_temperature", base)),
                        sv.hardware_error,
                        sv.torque,
                        sv.fault,
                        True,
                        now,
                    )
                self._check_alerts()
                self.counters["cycles"] += 1
            except _PortGone as exc:
                self._lose(str(exc))
                return self._stale_states(ServoFault.BUS_LOST)
            except PORT_ERRORS as exc:
                self._lose(f"port {self.port_name} failed: {exc}")
                return self._stale_states(ServoFault.BUS_LOST)
            stale = self._stale_states()
            return {
                name: replace(sv.state, fault=sv.fault, hardware_error=sv.hardware_error, torque=sv.torque)
                if sv.state is not None and sv.spec.id in fresh
                else stale[name]
                for name, sv in self._servos.items()
            }

    def write_goals(self, goals: GoalsArg) -> WriteResult:
        applied, clamps = self.prepare_goals(goals)
        with self._lock:
            if not self._maybe_reconnect():
                return WriteResult({}, tuple(clamps), {j: f"bus {self._status.value}" for j in applied}, self._status)
            try:
                held = self._watch()
                velocities, positions, sent, skipped, clamps = self._encode_goals(applied, clamps, held)
                self.counters["clamps"] += len(clamps)
                self._sync_write("goal_velocity", velocities)
                self._sync_write("goal_position", positions)
            except ServoCommandError as exc:
                return WriteResult({}, tuple(clamps), {j: str(exc) for j in applied}, self._bus_status())
            except _PortGone as exc:
                self._lose(str(exc))
                return WriteResult({}, tuple(clamps), {j: "bus lost" for j in applied}, BusStatus.LOST)
            except PORT_ERRORS as exc:
                self._lose(f"port {self.port_name} failed: {exc}")
                return WriteResult({}, tuple(clamps), {j: "bus lost" for j in applied}, BusStatus.LOST)
            return WriteResult(sent, tuple(clamps), skipped, self._bus_status())

    def _encode_goals(
        self, applied: dict[str, float], clamps: list[Clamp], held: set[str]
    ) -> tuple[dict[int, int], dict[int, int], dict[str, float], dict[str, str], list[Clamp]]:
        """Register values per ID for the wheels' Goal Velocity and the rest's Goal Position, with
        what was sent in joint units, what was skipped and why, and the clamps (a position-mode
        goal outside the one turn is clamped again)."""
        velocities: dict[int, int] = {}
        positions: dict[int, int] = {}
        sent: dict[str, float] = {}
        skipped: dict[str, str] = {}
        for name, value in applied.items():
            sv = self._servos[name]
            if sv.fault != ServoFault.OK:
                skipped[name] = sv.message or sv.fault.value
                continue
            if name in held:
                skipped[name] = "its bus watchdog had expired: cleared and re-armed, holding until the next goal"
                continue
            c = sv.conv
            if sv.spec.is_velocity:
                raw = max(-sv.velocity_limit, min(sv.velocity_limit, c.joint_rate_to_velocity(value)))
                velocities[sv.spec.id] = raw
            else:
                raw = c.joint_to_ticks(value)
                if sv.spec.mode == OperatingMode.POSITION:  # one turn: 0 .. ticks_per_turn - 1
                    top = self.units.ticks_per_turn - 1
                    if not 0 <= raw <= top:
                        lo, hi = sorted((c.ticks_to_joint(0), c.ticks_to_joint(top)))
                        raw = min(max(raw, 0), top)
                        value = c.ticks_to_joint(raw)
                        earlier = [k for k in clamps if k.joint == name]
                        requested = earlier[0].requested if earlier else applied[name]
                        clamps = [k for k in clamps if k.joint != name]
                        clamps.append(
                            Clamp(name, requested, value, max(lo, sv.spec.goal_lo), min(hi, sv.spec.goal_hi), sv.spec.unit)
                        )
                positions[sv.spec.id] = raw
            sent[name] = value
        return velocities, positions, sent, skipped, clamps

    def set_torque(self, enabled: bool, joints: Iterable[str] | None = None) -> CommandResult:
        specs = self.select(joints)
        with self._lock:
            if not self._maybe_reconnect():
                return CommandResult((), {sp.name: f"bus {self._status.value}" for sp in specs})
            done: list[str] = []
            refused: dict[str, str] = {}
            try:
                for sp in specs:
                    sv = self._servos[sp.name]
                    if sv.fault in (ServoFault.NO_REPLY, ServoFault.WRONG_MODEL, ServoFault.CONFIG_ERROR):
                        refused[sp.name] = sv.message
                        continue
                    if enabled and sv.fault == ServoFault.HARDWARE_ERROR:
                        refused[sp.name] = f"{sv.message}: reboot first"
                        continue
                    try:
                        if enabled and not sv.torque:  # hold where it is: torque on never jumps
                            self._hold(sv)
                        self._write(sv, "torque_enable", int(bool(enabled)))
                        sv.torque = bool(enabled)
                        done.append(sp.name)
                    except ServoTimeoutError as exc:
                        self._mark(sv, ServoFault.NO_REPLY, str(exc))
                        refused[sp.name] = str(exc)
                    except ServoCommandError as exc:
                        refused[sp.name] = str(exc)
                self._check_alerts()
            except _PortGone as exc:
                self._lose(str(exc))
            except PORT_ERRORS as exc:
                self._lose(f"port {self.port_name} failed: {exc}")
            for name in list(done):
                sv = self._servos[name]
                if enabled and sv.fault != ServoFault.OK:
                    done.remove(name)
                    refused[name] = sv.message
            return CommandResult(tuple(done), refused)

    def reboot(self, joints: Iterable[str] | None = None) -> CommandResult:
        specs = self.select(joints)
        with self._lock:
            if not self._maybe_reconnect():
                return CommandResult((), {sp.name: f"bus {self._status.value}" for sp in specs})
            done: list[str] = []
            refused: dict[str, str] = {}
            try:
                for sp in specs:
                    sv = self._servos[sp.name]
                    try:
                        self._txrx(sv, "reboot", self._ph.reboot)
                        self._txrx(sv, "ping after reboot", self._ph.ping)
                    except (ServoTimeoutError, ServoCommandError) as exc:
                        refused[sp.name] = str(exc)
                        continue
                    self._alerts.discard(sp.id)
                    sv.hardware_error = HardwareError.NONE
                    sv.torque = False
                    self._configure(sv)
                    if sv.fault == ServoFault.OK:
                        done.append(sp.name)
                    else:
                        refused[sp.name] = sv.message
            except _PortGone as exc:
                self._lose(str(exc))
            except PORT_ERRORS as exc:
                self._lose(f"port {self.port_name} failed: {exc}")
            return CommandResult(tuple(done), refused)

    def ping(self, joint: str) -> int:
        """Model number of one servo; :class:`ServoTimeoutError` naming it if it does not answer."""
        (sp,) = self.select([joint])
        with self._lock:
            if self._port is None:
                raise ServoTimeoutError(f"{self._who(self._servos[sp.name])}: bus {self._status.value} ({self._message})")
            try:
                return int(self._txrx(self._servos[sp.name], "ping", self._ph.ping))
            except _PortGone as exc:
                self._lose(str(exc))
                raise ServoTimeoutError(f"{self._who(self._servos[sp.name])}: {exc}") from None
            except PORT_ERRORS as exc:
                self._lose(f"port {self.port_name} failed: {exc}")
                raise ServoTimeoutError(f"{self._who(self._servos[sp.name])}: port failed") from None

    def _bus_status(self) -> BusStatus:
        if self._status in (BusStatus.LOST, BusStatus.CLOSED):
            return self._status
        if any(sv.fault != ServoFault.OK for sv in self._servos.values()):
            return BusStatus.DEGRADED
        return BusStatus.OK

    def health(self) -> BusHealth:
        with self._lock:
            counters = dict(self.counters)
            if self._port is not None:
                counters["tx_bytes"] += self._port.tx_bytes
                counters["rx_bytes"] += self._port.rx_bytes
            lost = self._status == BusStatus.LOST
            servos = {
                name: ServoHealth(
                    name, sv.spec.id, ServoFault.BUS_LOST if lost else sv.fault, sv.hardware_error, sv.torque,
                    self._message if lost else sv.message,
                )
                for name, sv in self._servos.items()
            }
            return BusHealth(self._bus_status(), self.url, servos, self._message, counters)

    @property
    def byte_counts(self) -> tuple[int, int]:
        """(sent, received) bytes on the current port since it was opened."""
        p = self._port
        return (p.tx_bytes, p.rx_bytes) if p is not None else (0, 0)

    def close(self) -> None:
        with self._lock:
            self._close_port()
            self._status = BusStatus.CLOSED
            self._message = "closed"
