"""A Pololu Jrk G2 driving the arm lift's actuator, emulated on a pseudo-terminal.

The driver opens the pty's slave (or a symlink to it) as it would the Jrk's USB command port. The
emulator speaks both serial protocols of the guide's Section 12 (compact, and Pololu addressed to
its device number; other devices' commands are ignored, as on a shared line): Set target, Stop
motor, Get variables (0xE5) and the one-byte Get variable commands, of which Get error flags
halting (0xB3) clears latched errors (Section 7.7) and Get error flags occurred (0xB5) clears that
variable. Unknown command bytes set the "serial protocol" bit of Error flags occurred.

The lever: its elevation moves towards the Target (Scaled feedback counts, through the
description's calibration) at ``speed_deg_s``, by default :data:`UNCAPPED_SPEED_FACTOR` times the
description's ``arm_lift_rate_deg``: the actuator itself is faster than the description allows, so
it is the driver's ramp that keeps the lever within the limit. Feedback and Scaled feedback are the
same number here (a Jrk whose feedback scaling spans 0-4095). The motor is off, and the lever
still, while any bit of Error flags halting is set, "awaiting command" included: at power-up (as a
Jrk in serial input mode, Section 11), after Stop motor, and while a fault lasts.

:meth:`JrkEmulator.set_feedback_disconnected` injects the "feedback disconnect" error (bit 5):
halting while the potentiometer is off, and latched after it comes back until errors are cleared;
Feedback reads 0 meanwhile. :meth:`JrkEmulator.set_silent` makes it answer nothing.

Fidelity: a pty has no wire, so replies come as fast as the thread runs whatever the baud rate;
there is no PID loop (the lever moves at constant speed to the target and stops there).
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from robot_agent.actuators import jrk_g2 as j
from robot_agent.description import RobotDescription, load_description
from robot_agent.emulated_pty import PtyEndpoint, PtyServer

__all__ = ["UNCAPPED_SPEED_FACTOR", "EmulatorStats", "JrkEmulator", "JrkEmulatorError"]

UNCAPPED_SPEED_FACTOR = 3.0  # the bare actuator's speed as a multiple of the description's rate limit
VARIABLES_SIZE = 0x35  # bytes of variable data (Section 10: Input at 0x00 to the last at 0x34)
TICK_S = 0.005  # the model's step while nobody talks


class JrkEmulatorError(RuntimeError):
    pass


@dataclass
class EmulatorStats:
    rx_bytes: int = 0
    tx_bytes: int = 0
    commands: int = 0
    targets: int = 0
    stops: int = 0
    clears: int = 0
    reads: int = 0
    ignored: int = 0  # addressed to another device


class JrkEmulator(PtyServer):
    """Serve one Jrk G2 on a pty. Use as a context manager, or :meth:`start` / :meth:`stop`."""

    def __init__(
        self,
        desc: RobotDescription | None = None,
        *,
        link: str | os.PathLike[str] | None = None,
        device: int | None = None,
        speed_deg_s: float | None = None,
        start_deg: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        desc = desc or load_description()
        cfg = desc.arm_lift
        self.device = cfg.device if device is None else device
        if not 0 <= self.device <= j.DEVICE_MAX:
            raise JrkEmulatorError(f"device number {self.device} is outside 0-{j.DEVICE_MAX}")
        (d0, d1), (c0, c1) = cfg.calibration_deg, cfg.calibration_counts
        self._d0, self._c0, self._counts_per_deg = d0, c0, (c1 - c0) / (d1 - d0)
        lim = desc.limits.arm_lift_deg
        self.lo_deg, self.hi_deg = lim.lo, lim.hi
        self.speed_deg_s = speed_deg_s or UNCAPPED_SPEED_FACTOR * desc.limits.arm_lift_rate_deg
        self.baud = cfg.baud
        self.clock = clock
        super().__init__(PtyEndpoint(link, error=JrkEmulatorError), "jrk-emulator")
        self._lock = threading.RLock()
        self.elevation_deg = self.lo_deg if start_deg is None else start_deg
        self.target = round(self._counts(self.elevation_deg))
        self.halting = j.ERROR_AWAITING_COMMAND
        self.occurred = j.ERROR_AWAITING_COMMAND
        self.feedback_disconnected = False
        self.silent = False
        self.stats = EmulatorStats()
        self._parser = j.CommandParser()
        self._last = clock()

    # -- the lever ---------------------------------------------------------------------------------

    def _counts(self, deg: float) -> float:
        return self._c0 + (deg - self._d0) * self._counts_per_deg

    def _degrees(self, counts: float) -> float:
        return self._d0 + (counts - self._c0) / self._counts_per_deg

    def _advance(self, now: float) -> None:
        dt, self._last = max(0.0, now - self._last), now
        if self.halting:
            return  # motor off
        goal = min(max(self._degrees(self.target), self.lo_deg), self.hi_deg)  # the lever's end stops
        step = self.speed_deg_s * dt
        self.elevation_deg += min(step, max(-step, goal - self.elevation_deg))

    def scaled_feedback(self) -> int:
        with self._lock:
            self._advance(self.clock())
            if self.feedback_disconnected:
                return 0
            return min(max(round(self._counts(self.elevation_deg)), 0), j.TARGET_MAX)

    def variables(self) -> bytes:
        """The variable data as a Jrk would return it (Section 10, little-endian)."""
        data = bytearray(VARIABLES_SIZE)
        fb = self.scaled_feedback()
        with self._lock:
            for offset, value in ((0x00, self.target), (j.VAR_TARGET, self.target), (j.VAR_FEEDBACK, fb),
                                  (j.VAR_SCALED_FEEDBACK, fb), (j.VAR_ERROR_FLAGS_HALTING, self.halting),
                                  (j.VAR_ERROR_FLAGS_OCCURRED, self.occurred)):
                data[offset:offset + 2] = value.to_bytes(2, "little")
        return bytes(data)

    # -- test API ----------------------------------------------------------------------------------

    def set_feedback_disconnected(self, disconnected: bool) -> None:
        with self._lock:
            self._advance(self.clock())
            self.feedback_disconnected = disconnected
            if disconnected:
                self._raise(j.ERROR_FEEDBACK_DISCONNECT)

    def set_silent(self, silent: bool) -> None:
        with self._lock:
            self.silent = silent

    @property
    def awaiting_command(self) -> bool:
        with self._lock:
            return bool(self.halting & j.ERROR_AWAITING_COMMAND)

    @property
    def elevation(self) -> float:
        """The lever's true elevation, deg."""
        with self._lock:
            self._advance(self.clock())
            return self.elevation_deg

    def _raise(self, bits: int) -> None:
        self.halting |= bits
        self.occurred |= bits

    # -- protocol ----------------------------------------------------------------------------------

    def handle_bytes(self, data: bytes) -> bytes:
        """Run the protocol on received bytes; what the Jrk sends back."""
        out = bytearray()
        with self._lock:
            self._advance(self.clock())
            self.stats.rx_bytes += len(data)
            errors = self._parser.protocol_errors
            for cmd in self._parser.feed(data):
                if cmd.device is not None and cmd.device != self.device:
                    self.stats.ignored += 1
                    continue
                self.stats.commands += 1
                out += self._execute(cmd)
            if self._parser.protocol_errors != errors:
                self.occurred |= j.ERROR_SERIAL_PROTOCOL
            if self.silent:
                return b""
            self.stats.tx_bytes += len(out)
        return bytes(out)

    def _execute(self, cmd: j.Command) -> bytes:
        c = cmd.command
        if j.CMD_SET_TARGET <= c <= j.CMD_SET_TARGET + 0x1F:
            self.target = (c & 0x1F) | cmd.data[0] << 5
            self.halting &= ~j.ERROR_AWAITING_COMMAND
            self.stats.targets += 1
            return b""
        if c == j.CMD_STOP_MOTOR:
            self._raise(j.ERROR_AWAITING_COMMAND)
            self.stats.stops += 1
            return b""
        if c == j.CMD_GET_VARIABLES:
            offset, length = cmd.data
            self.stats.reads += 1
            if length > j.MAX_READ:
                self.occurred |= j.ERROR_SERIAL_PROTOCOL
                return b""
            return self.variables()[offset:offset + length].ljust(length, b"\0")
        # one-byte Get variable: 0x80 + (offset + 1) for 8 bits, 0xA0 + (offset + 1) for 16
        wide = c >= j.CMD_GET_VARIABLE_16
        offset = c - (j.CMD_GET_VARIABLE_16 if wide else 0x80) - 1
        reply = self.variables()[offset:offset + (2 if wide else 1)]
        self.stats.reads += 1
        if wide and offset == j.VAR_ERROR_FLAGS_HALTING:
            self.stats.clears += 1
            # latched errors clear; a condition still present (or awaiting command) stays
            present = j.ERROR_FEEDBACK_DISCONNECT if self.feedback_disconnected else 0
            self.halting &= j.ERROR_AWAITING_COMMAND | present
        elif wide and offset == j.VAR_ERROR_FLAGS_OCCURRED:
            self.occurred = 0
        return reply

    # -- serving (PtyServer starts and stops the thread) --------------------------------------------

    def _serve(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._pty.master, self._pty.wake_r], [], [], TICK_S)
            if self._pty.wake_r in ready:
                return
            if self._pty.master not in ready:
                with self._lock:
                    self._advance(self.clock())
                continue
            try:
                data = os.read(self._pty.master, 4096)
            except OSError:  # no client has the slave open (EIO): wait for one
                self._stop.wait(TICK_S)
                continue
            reply = self.handle_bytes(data)
            if reply:
                with contextlib.suppress(OSError):
                    os.write(self._pty.master, reply)
