"""The real servo bus: XM430-W350-T servos on a Protocol 2.0 bus, through the dynamixel-sdk.

One control cycle is one read of every servo plus one sync write of Goal Velocity (wheels) and
one of Goal Position (legs, pan, tilt). What the read carries, and whether it is a Fast Sync Read
(where the firmware has it) or a plain Sync Read, is :mod:`~robot_agent.servos.dynamixel.cycle_reads`
(``legacy_cycle=True`` keeps the cycle as it was before, for the benchmark's comparison).

Register addresses, sizes and signedness come from the model's control table (the one the
emulator serves, :mod:`~robot_agent.servos.dynamixel.control_table`, selected by the description's
``servos.model``); every other number from the robot description: units and gearing, IDs and
operating modes, the baud rate, ``max_retries`` and ``timeout_ms``. The register I/O itself, with
its bounded retries and the SDK's port, is :mod:`~robot_agent.servos.dynamixel.register_io`.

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

Units: the interface's (rad, rad/s at the joint, A, V, degC); register units stay inside.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace

from robot_agent.description import DescriptionError, RobotDescription
from robot_agent.servos.bus import (
    BusHealth,
    BusStatus,
    BusUrlError,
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
from robot_agent.servos.dynamixel.control_table import control_table_for
from robot_agent.servos.dynamixel.cycle_reads import (
    FAST_BLOCK,
    FAST_READ_GIVE_UP,
    SLOW_READ_HZ,
    STATE_BLOCK,
    CycleReads,
)
from robot_agent.servos.dynamixel.protocol import (
    BUS_WATCHDOG_EXPIRED,
    BUS_WATCHDOG_UNIT_S,
    RETURN_DELAY_UNIT_S,
    HardwareError,
)
from robot_agent.servos.dynamixel.register_io import PORT_ERRORS, PortGone, RegisterIO
from robot_agent.servos.dynamixel.servo_record import ServoRecord, encode_goals
from robot_agent.servos.dynamixel.units import JointConversion, ServoUnits, bus_watchdog_units

__all__ = [
    "FAST_BLOCK",
    "FAST_READ_GIVE_UP",
    "SLOW_READ_HZ",
    "STATE_BLOCK",
    "WATCHDOG_ALARM_FRACTION",
    "WATCHDOG_CHECK_INTERVAL_S",
    "DynamixelBus",
]

# A silence of ours on the bus this long, as a fraction of the armed Bus Watchdog time, prompts a
# check of register 98: a check is one small read, a missed expiry refuses goals until the next.
WATCHDOG_ALARM_FRACTION = 0.5
# Register 98 is read at least this often (s) anyway, as a backstop (about 1 Hz: ~70 bytes/s fast).
WATCHDOG_CHECK_INTERVAL_S = 1.0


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
        legacy_cycle: bool = False,
    ) -> None:
        super().__init__(desc)
        s = desc.servos
        self.port_name = port
        self.baud = baud or s.baud
        self.table = control_table_for(s)
        if self.baud not in self.table.baud_codes:
            rates = ", ".join(map(str, sorted(self.table.baud_codes)))
            raise BusUrlError(f"baud {self.baud} is not a rate the {self.table.model} can do ({rates})")
        self.url = f"dynamixel:{port}?baud={self.baud}"
        self.max_retries = s.max_retries
        self.timeout_ms = s.timeout_ms
        self.return_delay_units = round(s.return_delay_us * 1e-6 / RETURN_DELAY_UNIT_S)
        self.io = RegisterIO(self.table, port, self.baud, s.protocol, s.max_retries, s.timeout_ms)
        self.units = ServoUnits.from_description(desc)
        self.reconnect_interval_s = (
            desc.control.watchdog_s if reconnect_interval_s is None else reconnect_interval_s
        )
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
        self._servos: dict[str, ServoRecord] = {}
        for name, spec in self.specs.items():
            centre = self.units.ticks_per_turn // 2 if spec.mode == OperatingMode.POSITION else 0
            conv = JointConversion(self.units, spec.gear, centre + int(homing.get(name, 0)))
            self._servos[name] = ServoRecord(spec, conv, conv.joint_rate_limit_units(spec.rate_limit))
        self._by_id = {sv.spec.id: sv for sv in self._servos.values()}
        self._status = BusStatus.LOST
        self._message = "not connected"
        self._next_attempt = 0.0
        self._ever_connected = False
        # the driver's own counters; health() adds the cycle reads' fast_read_fallbacks and the link's
        # (retries, CRC errors, timeouts, bytes)
        self.counters = {"cycles": 0, "losses": 0, "reconnects": 0, "clamps": 0, "watchdog_trips": 0}
        self.reads = CycleReads(self.io, self.units, self._servos, desc.control.rate_hz, self.url, legacy_cycle)
        self._periodic_read = False  # this cycle's read_all carried a periodic read (see _watch)
        if connect:
            self.connect(strict=strict)

    # -- register I/O, with this servo named in the errors ------------------------------------

    def _read(self, sv: ServoRecord, name: str) -> int:
        return self.io.read(sv.spec.id, sv.who, name)

    def _write(self, sv: ServoRecord, name: str, value: int) -> None:
        self.io.write(sv.spec.id, sv.who, name, value)

    def _sync_read(
        self, what: str | tuple[int, int], servos: list[ServoRecord], attempts: int | None = None
    ) -> dict[int, tuple[bytes, int]]:
        return self.io.sync_read(what, [sv.spec.id for sv in servos], attempts)

    # -- how the cycle reads (:class:`CycleReads`) ---------------------------------------------

    @property
    def fast_sync_read(self) -> bool:
        """Whether the cycle reads with Fast Sync Read (found at connect)."""
        return self.reads.fast

    @property
    def read_method(self) -> str:
        """How the cycle reads, and why when it is not Fast Sync Read."""
        return self.reads.method

    @property
    def slow_every(self) -> int:
        """Cycles per whole-block read."""
        return self.reads.slow_every

    @property
    def legacy_cycle(self) -> bool:
        """Whether the cycle is the one before issue 14 (plain sync read of the whole block, every cycle)."""
        return self.reads.legacy

    # -- connection ----------------------------------------------------------------------------

    def connect(self, strict: bool = False) -> bool:
        """(Re)open the port, find every servo and configure it (mode, velocity limit, hold goals,
        Bus Watchdog armed).

        Servos that do not answer are ``NO_REPLY``; with ``strict`` the first of them raises
        :class:`ServoTimeoutError`. Returns whether the bus is up."""
        with self._lock:
            was_lost = self._status == BusStatus.LOST and self._ever_connected
            try:
                self.io.open()
                servos = list(self._servos.values())
                models = self._sync_read("model_number", servos)
                models_base = self.table["model_number"].address
                if not models:
                    raise PortGone(f"no servo answered on {self.port_name} at {self.baud} baud")
                for sv in servos:
                    if sv.spec.id not in models:
                        why = self._no_reply_message(sv, "the model number query")
                        self._mark(sv, ServoFault.NO_REPLY, why)
                        continue
                    model = self.io.decode(models[sv.spec.id][0], "model_number", models_base)
                    if model != self.table.model_number:
                        why = f"{sv.who} is model {model}, expected {self.table.model_number}"
                        self._mark(sv, ServoFault.WRONG_MODEL, why)
                        continue
                    self._configure(sv, arm=False)
                # armed last, together: configuring the rest may take longer than the watchdog allows
                for sv in servos:
                    if sv.fault == ServoFault.OK:
                        self._guarded(sv, self._arm)
                self.reads.detect()
            except (PortGone, *PORT_ERRORS) as exc:
                self._lose(self._loss_reason(exc))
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

    def _no_reply_message(self, sv: ServoRecord, what: str) -> str:
        return (
            f"{sv.who} did not answer {what} within {self.timeout_ms:g} ms "
            f"({self.max_retries + 1} attempts)"
        )

    def _mark(self, sv: ServoRecord, fault: ServoFault, message: str) -> None:
        sv.fault = fault
        sv.message = message

    def _configure(self, sv: ServoRecord, arm: bool = True) -> None:
        """Bring one answering servo to the description's configuration; goals set to hold, Bus
        Watchdog cleared and (if ``arm``) armed."""
        try:
            hw = HardwareError(self._read(sv, "hardware_error_status"))
            torque = self._read(sv, "torque_enable") == 1
            mode = self._read(sv, "operating_mode")
            vlim = self._read(sv, "velocity_limit")
            delay = self._read(sv, "return_delay_time")
            if mode != sv.spec.mode or vlim != sv.velocity_limit or delay != self.return_delay_units:
                if torque:  # EEPROM area: writable only with torque off
                    self._write(sv, "torque_enable", 0)
                    torque = False
                if mode != sv.spec.mode:
                    self._write(sv, "operating_mode", int(sv.spec.mode))
                if vlim != sv.velocity_limit:
                    self._write(sv, "velocity_limit", sv.velocity_limit)
                if delay != self.return_delay_units:  # every status packet waits this long
                    self._write(sv, "return_delay_time", self.return_delay_units)
            self._restart_watchdog(sv, arm)
        except ServoTimeoutError as exc:
            self._mark(sv, ServoFault.NO_REPLY, str(exc))
            return
        except ServoCommandError as exc:
            self._mark(sv, ServoFault.CONFIG_ERROR, str(exc))
            return
        sv.torque = torque
        sv.slow = None  # the next cycle reads its whole block
        sv.hardware_error = HardwareError.NONE
        self._mark(sv, ServoFault.OK, "")
        if hw:
            self._hardware_fault(sv, hw)

    def _hold(self, sv: ServoRecord) -> None:
        """Goals that keep a servo where it is: a wheel at rest, a position servo where it is now."""
        if sv.spec.is_velocity:
            self._write(sv, "goal_velocity", 0)
        else:
            self._write(sv, "goal_position", self._read(sv, "present_position"))

    def _restart_watchdog(self, sv: ServoRecord, arm: bool = True) -> None:
        """Clear the Bus Watchdog as the e-manual says (0: goals are refused until then), hold, arm it."""
        self._write(sv, "bus_watchdog", 0)
        self._hold(sv)
        if arm:
            self._arm(sv)

    def _arm(self, sv: ServoRecord) -> None:
        self._write(sv, "bus_watchdog", self.watchdog_units)

    def _guarded(self, sv: ServoRecord, step: Callable[[ServoRecord], None]) -> None:
        """Run one step on a configured servo; a timeout or a refusal marks it (NO_REPLY, CONFIG_ERROR)."""
        try:
            step(sv)
        except ServoTimeoutError as exc:
            self._mark(sv, ServoFault.NO_REPLY, str(exc))
        except ServoCommandError as exc:
            self._mark(sv, ServoFault.CONFIG_ERROR, str(exc))

    def _watch(self, backstop: bool = True) -> set[str]:
        """Read Bus Watchdog of the servos in the cycle if we fell silent for long or (``backstop``)
        the backstop interval passed; bring back the expired ones. Returns their names."""
        port = self.io.port
        if port is None:
            raise PortGone("port closed")
        now = time.monotonic()
        silence = max(port.longest_gap_s, now - port.last_tx_s)
        if silence < WATCHDOG_ALARM_FRACTION * self.watchdog_s and (now < self._next_watchdog_check or not backstop):
            return set()
        self._next_watchdog_check = now + WATCHDOG_CHECK_INTERVAL_S
        watched = [sv for sv in self._servos.values() if sv.fault == ServoFault.OK]
        got = self.reads.read("bus_watchdog", watched)
        port.longest_gap_s = 0.0  # after the check's own packet, which ended the silence
        base = self.table["bus_watchdog"].address
        expired = [
            sv for sv in watched
            if sv.spec.id in got
            and self.io.decode(got[sv.spec.id][0], "bus_watchdog", base) == BUS_WATCHDOG_EXPIRED
        ]
        for sv in expired:
            self._guarded(sv, self._restart_watchdog)
        if expired:
            self.counters["watchdog_trips"] += len(expired)
            names = ", ".join(f"{sv.spec.name} (id {sv.spec.id})" for sv in expired)
            self._events.append(
                f"servo bus watchdog expired on {names}: stopped by itself after "
                f"{self.watchdog_s * 1000:.0f} ms "
                f"without an instruction packet (this driver's longest silence: {silence * 1000:.0f} ms); "
                "cleared and re-armed, holding"
            )
        return {sv.spec.name for sv in expired}

    def take_events(self) -> list[str]:
        """The one-line events (Bus Watchdog expiries found) since the last call, oldest first."""
        with self._lock:
            events, self._events = self._events, []
            return events

    def _hardware_fault(self, sv: ServoRecord, bits: HardwareError) -> None:
        sv.hardware_error = bits
        msg = f"{sv.who}: hardware error ({bits.describe()}); torque off until reboot"
        try:
            self._write(sv, "torque_enable", 0)
            sv.torque = False
        except (ServoTimeoutError, ServoCommandError) as exc:
            msg += f" (torque off not confirmed: {exc})"
        self._mark(sv, ServoFault.HARDWARE_ERROR, msg)

    def _check_alerts(self, every_servo: bool = False) -> list[ServoRecord]:
        """Fault the servos :meth:`CycleReads.hardware_errors` finds (torque off); returns them."""
        found = self.reads.hardware_errors(every_servo)
        for sv, bits in found:
            self._hardware_fault(sv, bits)
        return [sv for sv, _ in found]

    def _loss_reason(self, exc: Exception) -> str:
        """Why the bus is lost, for a :class:`PortGone` or one of ``PORT_ERRORS``."""
        return str(exc) if isinstance(exc, PortGone) else f"port {self.port_name} failed: {exc}"

    def _lose(self, reason: str) -> None:
        """The bus is gone: attempt the safe state, close, and schedule a reconnect."""
        if self._status in (BusStatus.OK, BusStatus.DEGRADED):
            self.counters["losses"] += 1
        if self.io.port is not None:
            wheels = {sv.spec.id: 0 for sv in self._servos.values() if sv.spec.is_velocity}
            try:
                self.io.sync_write("goal_velocity", wheels)
            except (PortGone, ServoCommandError, *PORT_ERRORS):
                pass
        self.io.close()
        self._status = BusStatus.LOST
        self._message = f"{reason}; wheel stop attempted, reconnecting every {self.reconnect_interval_s:g} s"
        self._next_attempt = time.monotonic() + self.reconnect_interval_s

    def _ready(self) -> bool:
        return self._maybe_reconnect()

    def _servo_faults(self) -> Iterable[ServoFault]:
        return (sv.fault for sv in self._servos.values())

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
        now = time.monotonic()
        return {name: sv.stale_state(now, fault) for name, sv in self._servos.items()}

    def read_all(self) -> dict[str, ServoState]:
        with self._lock:
            if not self._maybe_reconnect():
                return self._stale_states(ServoFault.BUS_LOST if self._status == BusStatus.LOST else None)
            try:
                self._reprobe()
                active = self.reads.in_cycle()
                block, whole, errors_due = self.reads.next_cycle(active)
                self._periodic_read = whole or errors_due
                self._watch(backstop=not self._periodic_read)
                got = self.reads.read(block, active)
                if active and not got:
                    raise PortGone(f"no servo answered on {self.port_name}")
                now = time.monotonic()
                read = [sv for sv in active if sv.spec.id in got]
                for sv in active:
                    if sv.spec.id not in got:
                        self._mark(sv, ServoFault.NO_REPLY, self._no_reply_message(sv, "the state read"))
                    elif whole:
                        self.reads.take_slow(sv, got[sv.spec.id][0])
                faulted = self._check_alerts(every_servo=errors_due)
                if faulted and not whole:  # its voltage or temperature may be why: read them now
                    for i, (data, _) in self.reads.read(self.reads.state_block, faulted).items():
                        self.reads.take_slow(self._by_id[i], data)
                fresh: set[int] = set()
                for sv in read:
                    fresh.add(sv.spec.id)
                    sv.state = self.reads.state(sv, got[sv.spec.id][0], block[0], now)
                self.counters["cycles"] += 1
            except (PortGone, *PORT_ERRORS) as exc:
                self._lose(self._loss_reason(exc))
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
                refused = {j: f"bus {self._status.value}" for j in applied}
                return WriteResult({}, tuple(clamps), refused, self._status)
            try:
                # a cycle whose read carried a periodic read leaves the watchdog backstop to the next
                periodic, self._periodic_read = self._periodic_read, False
                held = self._watch(backstop=not periodic)
                velocities, positions, sent, skipped, clamps = encode_goals(
                    self._servos, applied, clamps, held, self.units.ticks_per_turn
                )
                self.counters["clamps"] += len(clamps)
                self.io.sync_write("goal_velocity", velocities)
                self.io.sync_write("goal_position", positions)
            except ServoCommandError as exc:
                return WriteResult({}, tuple(clamps), {j: str(exc) for j in applied}, self._bus_status())
            except (PortGone, *PORT_ERRORS) as exc:
                self._lose(self._loss_reason(exc))
                return WriteResult({}, tuple(clamps), {j: "bus lost" for j in applied}, BusStatus.LOST)
            return WriteResult(sent, tuple(clamps), skipped, self._bus_status())

    def _set_torque(self, enabled: bool, specs: list[JointSpec]) -> CommandResult:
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
        except (PortGone, *PORT_ERRORS) as exc:
            self._lose(self._loss_reason(exc))
        for name in list(done):
            sv = self._servos[name]
            if enabled and sv.fault != ServoFault.OK:
                done.remove(name)
                refused[name] = sv.message
        return CommandResult(tuple(done), refused)

    def _reboot(self, specs: list[JointSpec]) -> CommandResult:
        done: list[str] = []
        refused: dict[str, str] = {}
        try:
            for sp in specs:
                sv = self._servos[sp.name]
                try:
                    self.io.reboot(sp.id, sv.who)
                    self.io.ping(sp.id, sv.who, "ping after reboot")
                except (ServoTimeoutError, ServoCommandError) as exc:
                    refused[sp.name] = str(exc)
                    continue
                self.io.alerts.discard(sp.id)
                sv.hardware_error = HardwareError.NONE
                sv.torque = False
                self._configure(sv)
                if sv.fault == ServoFault.OK:
                    done.append(sp.name)
                else:
                    refused[sp.name] = sv.message
        except (PortGone, *PORT_ERRORS) as exc:
            self._lose(self._loss_reason(exc))
        return CommandResult(tuple(done), refused)

    def ping(self, joint: str) -> int:
        """Model number of one servo; :class:`ServoTimeoutError` naming it if it does not answer."""
        (sp,) = self.select([joint])
        with self._lock:
            if self.io.port is None:
                who = self._servos[sp.name].who
                raise ServoTimeoutError(f"{who}: bus {self._status.value} ({self._message})")
            try:
                return self.io.ping(sp.id, self._servos[sp.name].who)
            except PortGone as exc:
                self._lose(str(exc))
                raise ServoTimeoutError(f"{self._servos[sp.name].who}: {exc}") from None
            except PORT_ERRORS as exc:
                self._lose(f"port {self.port_name} failed: {exc}")
                raise ServoTimeoutError(f"{self._servos[sp.name].who}: port failed") from None

    def health(self) -> BusHealth:
        with self._lock:
            counters = {
                **self.counters, "fast_read_fallbacks": self.reads.fallbacks, **self.io.totals(),
                "fast_sync_read": int(self.reads.fast),
            }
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
        p = self.io.port
        return (p.tx_bytes, p.rx_bytes) if p is not None else (0, 0)

    def close(self) -> None:
        with self._lock:
            self.io.close()
            self._status = BusStatus.CLOSED
            self._message = "closed"
