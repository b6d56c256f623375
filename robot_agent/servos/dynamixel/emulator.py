"""A Dynamixel Protocol 2.0 bus emulator serving XM430 control tables over a pseudo-terminal.

The vendor SDK and the real driver open the pty's slave (or a symlink to it) exactly as they
would open a USB adapter. The emulator answers ping, read, write, reg write/action, reboot, sync
read, fast sync read, sync write, bulk read and bulk write; checks CRCs (a corrupt instruction
addressed to a served ID gets a CRC error status) and undoes byte stuffing; answers with data
range, data length, access and instruction errors where an XM430 would; sets the Alert bit and
the Hardware Error Status bits of injected faults (and shuts torque off for the bits in the
Shutdown mask); stays silent for IDs it does not serve. Each servo
(:class:`~robot_agent.servos.dynamixel.emulated_servo.EmulatedServo`: its register file, its Bus
Watchdog and a first-order model, so Present Position and Present Velocity follow the goals,
capped at the Velocity Limit) is served from the model's control table, the same data the driver
reads its addresses from (:mod:`~robot_agent.servos.dynamixel.control_table`).

Time: the model runs on the emulator's clock (s, ``time.monotonic`` by default). A Bus Watchdog
that expires splits the motion at the instant of expiry, so the model stops exactly then, whether
or not anyone is talking: the pty thread wakes at the next expiry even when the bus is quiet.

What feeds a servo's watchdog: every instruction packet with a good CRC that the servo takes as
meant for it, whatever its outcome: one to its own ID; a broadcast ping, write, reg write or
action; a sync or bulk read or write that lists its ID. A sync or bulk packet that leaves it out
does not feed it (a servo its controller stopped addressing stops too), nor do status packets,
corrupt packets, or packets that arrive while it reboots.

Fast Sync Read: one status packet from the broadcast ID with every listed servo's part (error,
ID, data, running CRC; see :mod:`~robot_agent.servos.dynamixel.protocol`), in the order of the
request, sent after the first answering servo's Return Delay Time. A servo that does not answer
(silent, rebooting, a dropped reply, or one whose firmware lacks the instruction:
:meth:`BusEmulator.set_fast_sync_read`) leaves its part out, so the packet falls short of its
LEN, as on a real bus where the rest wait for it; a corrupted reply flips its part's CRC.

Fidelity notes: a pty has no wire, so replies arrive as fast as the threads run, whatever the
baud rate (the benchmark computes the wire time from byte counts). Replies to sync and bulk reads
come in the order of the request, skipping IDs that do not answer. The emulator only speaks
Protocol 2.0.
"""

from __future__ import annotations

import errno
import os
import select
import struct
import sys
import termios
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from robot_agent.description import RobotDescription, load_description
from robot_agent.emulated_pty import PtyEndpoint, PtyServer
from robot_agent.servos.bus import OperatingMode
from robot_agent.servos.dynamixel.control_table import control_table_for
from robot_agent.servos.dynamixel.emulated_servo import EmulatedServo, ServoSetup, WatchdogTrip
from robot_agent.servos.dynamixel.protocol import (
    BROADCAST_ID,
    MAX_ID,
    CorruptPacket,
    HardwareError,
    Instruction,
    Packet,
    PacketParser,
    StatusError,
    encode_fast_sync_part,
    encode_status,
    fast_sync_status_prefix,
)
from robot_agent.servos.dynamixel.reply_faults import ReplyFaults
from robot_agent.servos.dynamixel.servo_model import TIME_CONSTANT_S

__all__ = ["BusEmulator", "EmulatorError", "EmulatorStats", "parse_ids"]

DEFAULT_BAUD = 1_000_000  # what a servo's Baud Rate reads when the emulator's rate has no code


class EmulatorError(RuntimeError):
    pass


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


class BusEmulator(PtyServer):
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
        time_constant_s: float = TIME_CONSTANT_S,
        return_delay_time: int = 0,
        boot_time_s: float = 0.0,
        check_baud: bool = True,
        clock: Callable[[], float] = time.monotonic,
        on_watchdog: Callable[[WatchdogTrip], None] | None = None,
    ) -> None:
        desc = desc or load_description()
        s = desc.servos
        self.desc = desc
        self.table = control_table_for(s)
        self.model = s.model
        self.baud = baud or s.baud
        self.setup = ServoSetup(
            self.table,
            baud_code=self.table.baud_codes.get(self.baud, self.table.baud_codes[DEFAULT_BAUD]),
            return_delay_time=return_delay_time,
            nominal_voltage_units=round(desc.battery.nominal_v / s.voltage_unit_v),
            ticks_per_turn=s.ticks_per_turn,
            velocity_unit_rpm=s.velocity_unit_rpm,
            time_constant_s=time_constant_s,
            boot_time_s=boot_time_s,
        )
        self.check_baud = check_baud
        self.clock = clock
        self.on_watchdog = on_watchdog
        self.trips: list[WatchdogTrip] = []
        super().__init__(PtyEndpoint(link, error=EmulatorError), "dxl-emulator")
        self._lock = threading.RLock()
        ids = sorted(set(ids)) if ids is not None else [j.id for j in s.joints]
        self.servos: dict[int, EmulatedServo] = {}
        for i in ids:
            if not 0 <= i <= MAX_ID:
                raise EmulatorError(f"servo id {i} is outside 0-{MAX_ID}")
            self.servos[i] = EmulatedServo(i, self.setup, clock())
        # Servos of the description's position-mode joints (pan, tilt) rest at the centre of
        # their turn, which the driver takes as joint zero; the rest rest at tick 0.
        centred = {j.id for j in s.joints if j.mode == OperatingMode.POSITION}
        for i in self.servos:
            if i in centred:
                self.set_shaft(i, s.ticks_per_turn / 2)
        self.stats = EmulatorStats()
        self._parser = PacketParser()
        self._faults = ReplyFaults()
        self._last = clock()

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
            self.servos[dxl_id].set_shaft(ticks)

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
            self._faults.corrupt(count, ids)

    def drop_replies(self, count: int = 1, ids: Iterable[int] | None = None) -> None:
        with self._lock:
            self._faults.drop(count, ids)

    def set_silent(self, dxl_id: int, silent: bool = True) -> None:
        """Make a servo never reply (it still obeys writes it hears)."""
        with self._lock:
            self.servos[dxl_id].silent = silent

    def set_fast_sync_read(self, dxl_id: int, supported: bool = True) -> None:
        """Give a servo firmware with or without Fast Sync Read (without: it ignores the instruction)."""
        with self._lock:
            self.servos[dxl_id].fast_sync_read = supported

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
                    if s is not None and s.listening(now):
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

    def _answers(self, s: EmulatedServo) -> bool:
        """Whether a reply of ``s`` goes out (not silent, not dropped by an injection)."""
        if s.silent:
            return False
        if self._faults.dropped(s.id):
            self.stats.dropped += 1
            return False
        return True

    def _corrupts(self, s: EmulatedServo) -> bool:
        """Whether an injection corrupts this reply of ``s`` (taken once)."""
        if self._faults.corrupted(s.id):
            self.stats.corrupted += 1
            return True
        return False

    def _reply(
        self, out: list[tuple[float, bytes]], s: EmulatedServo, err: StatusError | int, params: bytes = b""
    ) -> None:
        if not self._answers(s):
            return
        pkt = bytearray(encode_status(s.id, s.error_byte(err), params))
        if self._corrupts(s):
            pkt[-1] ^= 0xFF
        self.stats.replies += 1
        out.append((s.reply_delay_s, bytes(pkt)))

    def _fast_sync_read(
        self, out: list[tuple[float, bytes]], addr: int, length: int, ids: bytes, now: float
    ) -> None:
        """One status packet with the part of every listed servo that answers (see the module docstring)."""
        wire = bytearray(fast_sync_status_prefix(len(ids), length))
        delay: float | None = None
        for dxl_id in ids:
            known = self.servos.get(dxl_id)
            if known is None or not known.fast_sync_read:
                continue  # firmware without it: an instruction it does not know, not even a packet for it
            s = self._member(dxl_id, now)
            if s is None or s.get("status_return_level") < 1 or not self._answers(s):
                continue
            err, data = s.read(addr, length)
            data = data if err == StatusError.NONE else bytes(length)  # the part keeps its size
            part = bytearray(encode_fast_sync_part(wire, s.id, s.error_byte(err), data))
            if self._corrupts(s):
                part[-1] ^= 0xFF  # the servos after it carry the CRC on over the bytes as sent
            wire += part
            if delay is None:
                delay = s.reply_delay_s
        if delay is not None:
            self.stats.replies += 1
            out.append((delay, bytes(wire)))

    def _targets(self, packet_id: int, now: float) -> list[EmulatedServo]:
        """The listening servos a packet to ``packet_id`` is for; it feeds their Bus Watchdogs."""
        if packet_id != BROADCAST_ID:
            s = self._member(packet_id, now)
            return [s] if s is not None else []
        targets = [s for s in self.servos.values() if s.listening(now)]
        for s in targets:
            s.feed_watchdog(now)
        return targets

    def _member(self, dxl_id: int, now: float) -> EmulatedServo | None:
        """The listening servo a sync/bulk entry (or a unicast packet) names; it feeds its Bus Watchdog."""
        s = self.servos.get(dxl_id)
        if s is None or not s.listening(now):
            return None
        s.feed_watchdog(now)
        return s

    def _dispatch(self, p: Packet, now: float, out: list[tuple[float, bytes]]) -> None:
        inst = p.instruction
        bcast = p.id == BROADCAST_ID
        params = p.params
        if inst == Instruction.PING:
            for s in self._targets(p.id, now):
                identity = struct.pack("<HB", s.get("model_number"), s.get("firmware_version"))
                self._reply(out, s, StatusError.NONE, identity)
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
        elif inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ) and bcast:
            if len(params) < 5:
                return
            addr, length = struct.unpack("<HH", params[:4])
            if inst == Instruction.FAST_SYNC_READ:
                self._fast_sync_read(out, addr, length, params[4:], now)
                return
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
            # factory reset, clear, fast bulk read and anything unknown: not emulated
            for s in self._targets(p.id, now) if not bcast else []:
                self._reply(out, s, StatusError.INSTRUCTION)

    # -- the pty thread ------------------------------------------------------------------------

    def _baud_ok(self) -> bool:
        if not self.check_baud:
            return True
        want = getattr(termios, f"B{self.baud}", None)
        try:
            have = termios.tcgetattr(self._pty.slave)[5]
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
                ready, _, _ = select.select([self._pty.master, self._pty.wake_r], [], [], self._wait_s(poll_s))
            except (OSError, ValueError):
                return
            if self._pty.wake_r in ready:
                return
            if self._pty.master not in ready:
                with self._lock:  # quiet bus: time still passes, and watchdogs expire
                    now = self.clock()
                    self._advance(now)
                    self._parser.feed(b"", now)
                continue
            try:
                data = os.read(self._pty.master, 4096)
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
                    os.write(self._pty.master, reply)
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
        if a > b or a < 0 or b > MAX_ID:
            raise ValueError(f"bad id range {part!r}: ids are 0-{MAX_ID}, low to high")
        ids.update(range(a, b + 1))
    if not ids:
        raise ValueError(f"bad id list {text!r}: no ids")
    return sorted(ids)
