"""A simulated servo bus, in process: first-order servo dynamics, the description's speed limits,
and faults a test can inject.

Time does not pass by itself: call :meth:`SimServoBus.step` (or :meth:`advance_to`) so tests and
the simulator can run faster than real time. With ``realtime=True`` (what ``open_bus("sim")``
gives) every call first advances to ``time.monotonic()``.

Dynamics, per servo in joint units, are the simulated XM430's (shared with the emulator:
:mod:`robot_agent.servos.dynamixel.servo_model`), with one time constant ``tau``:
- velocity mode (wheels): the rate approaches the goal rate as ``1 - exp(-t/tau)``;
- position modes (legs, pan, tilt): the angle approaches the goal first-order, but never faster
  than the joint's rate limit (a straight line at the limit, then the exponential tail);
- torque off: the rate decays to zero with the same ``tau``.
The fault semantics match the real driver: a servo that reports a hardware error is torqued off
and reported, and comes back only through :meth:`reboot`. Which errors the servo shuts its own
torque off for is the model's default Shutdown mask, from its control table.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum

from robot_agent.description import RobotDescription
from robot_agent.servos.bus import (
    BusHealth,
    BusStatus,
    CommandResult,
    GoalsArg,
    JointSpec,
    ServoBus,
    ServoFault,
    ServoHealth,
    ServoState,
    WriteResult,
)
from robot_agent.servos.dynamixel.control_table import control_table_for
from robot_agent.servos.dynamixel.protocol import HardwareError
from robot_agent.servos.dynamixel.servo_model import (
    AMBIENT_TEMPERATURE_C,
    OVERHEAT_TEMPERATURE_C,
    TIME_CONSTANT_S,
    approach,
    relax,
)

UNDERVOLTAGE_FRACTION = 0.5  # an injected voltage fault reads this fraction of the nominal voltage


class SimFault(StrEnum):
    OVERLOAD = "overload"
    OVERHEATING = "overheating"
    VOLTAGE = "voltage"
    NO_REPLY = "no_reply"


_FAULT_BITS = {
    SimFault.OVERLOAD: HardwareError.OVERLOAD,
    SimFault.OVERHEATING: HardwareError.OVERHEATING,
    SimFault.VOLTAGE: HardwareError.INPUT_VOLTAGE,
}


@dataclass
class _SimServo:
    spec: JointSpec
    position: float = 0.0
    velocity: float = 0.0
    goal: float = 0.0
    torque: bool = False
    hardware_error: HardwareError = HardwareError.NONE
    persistent: HardwareError = HardwareError.NONE
    no_reply: bool = False
    fault: ServoFault = ServoFault.OK
    message: str = ""
    temperature: float = AMBIENT_TEMPERATURE_C
    voltage: float = 0.0
    current: float = 0.0
    last: ServoState | None = field(default=None, repr=False)


class SimServoBus(ServoBus):
    """In-process servo bus. Extra API for tests: :meth:`step`, :meth:`inject`, :meth:`clear`,
    :meth:`disconnect`, :meth:`reconnect`, :meth:`set_position`, :attr:`servos`."""

    def __init__(
        self,
        desc: RobotDescription,
        *,
        time_constant_s: float = TIME_CONSTANT_S,
        realtime: bool = False,
        clock: Callable[[], float] | None = None,
        initial: dict[str, float] | None = None,
    ) -> None:
        super().__init__(desc)
        if time_constant_s <= 0:
            raise ValueError(f"time constant must be positive, got {time_constant_s}")
        self.url = "sim"
        self.tau = time_constant_s
        self._clock = clock or (time.monotonic if realtime else None)
        self.time = self._clock() if self._clock else 0.0
        self._nominal_v = desc.battery.nominal_v
        # the errors the servo shuts its own torque off for: its default Shutdown mask
        self.self_shutdown = HardwareError(control_table_for(desc.servos)["shutdown"].initial)
        self.servos: dict[str, _SimServo] = {
            name: _SimServo(spec, voltage=self._nominal_v) for name, spec in self.specs.items()
        }
        for name, value in (initial or {}).items():
            self.set_position(name, value)
        self.counters = {"reads": 0, "writes": 0, "reboots": 0, "clamps": 0}

    # -- time ----------------------------------------------------------------------------------

    def step(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"cannot step back in time ({dt} s)")
        with self._lock:
            for s in self.servos.values():
                self._integrate(s, dt)
            self.time += dt

    def advance_to(self, t: float) -> None:
        if t > self.time:
            self.step(t - self.time)

    def _tick(self) -> None:
        if self._clock is not None:
            self.advance_to(self._clock())

    def _integrate(self, s: _SimServo, dt: float) -> None:
        spec = s.spec
        if spec.is_velocity or not s.torque:
            target = s.goal if (s.torque and spec.is_velocity) else 0.0
            s.velocity, dx = relax(s.velocity, target, self.tau, dt)
            s.position += dx
        else:
            s.position, s.velocity = approach(s.position, s.goal, spec.rate_limit, self.tau, dt)

    # -- test hooks ----------------------------------------------------------------------------

    def set_position(self, joint: str, value: float) -> None:
        s = self.servos[self.select([joint])[0].name]
        s.position = float(value)
        if not s.spec.is_velocity:
            s.goal = s.position

    def inject(
        self, joint: str, fault: SimFault | str, *, persistent: bool = False, value: float | None = None
    ) -> None:
        """Inject a fault; ``persistent`` hardware errors come back after a reboot."""
        fault = SimFault(fault)
        with self._lock:
            s = self.servos[self.select([joint])[0].name]
            if fault == SimFault.NO_REPLY:
                s.no_reply = True
                return
            bit = _FAULT_BITS[fault]
            s.hardware_error |= bit
            if persistent:
                s.persistent |= bit
            if fault == SimFault.OVERHEATING:
                s.temperature = OVERHEAT_TEMPERATURE_C if value is None else value
            elif fault == SimFault.VOLTAGE:
                s.voltage = self._nominal_v * UNDERVOLTAGE_FRACTION if value is None else value
            elif fault == SimFault.OVERLOAD and value is not None:
                s.current = value
            if bit & self.self_shutdown:
                s.torque = False

    def clear(self, joint: str, fault: SimFault | str = SimFault.NO_REPLY) -> None:
        """Clear an injected no-reply (hardware errors clear only by :meth:`reboot`)."""
        if SimFault(fault) == SimFault.NO_REPLY:
            self.servos[self.select([joint])[0].name].no_reply = False

    def disconnect(self, reason: str = "simulated bus disconnected") -> None:
        with self._lock:
            self._status = BusStatus.LOST
            self._message = reason
            self._safe_state()

    def reconnect(self) -> None:
        with self._lock:
            self._status = BusStatus.OK
            self._message = ""

    def _safe_state(self) -> None:
        for s in self.servos.values():
            s.goal = 0.0 if s.spec.is_velocity else s.position

    # -- the interface -------------------------------------------------------------------------

    def _refresh_faults(self) -> None:
        for s in self.servos.values():
            if s.no_reply:
                if s.fault == ServoFault.OK:
                    s.fault = ServoFault.NO_REPLY
                    s.message = f"servo {s.spec.name!r} (id {s.spec.id}): no reply"
                continue
            if s.fault == ServoFault.NO_REPLY:
                s.fault, s.message = ServoFault.OK, ""
            if s.hardware_error and s.fault != ServoFault.HARDWARE_ERROR:
                s.fault = ServoFault.HARDWARE_ERROR
                s.torque = False
                s.message = (
                    f"servo {s.spec.name!r} (id {s.spec.id}): hardware error "
                    f"({s.hardware_error.describe()}); torque off until reboot"
                )

    def read_all(self) -> dict[str, ServoState]:
        with self._lock:
            self._tick()
            self.counters["reads"] += 1
            lost = self._status == BusStatus.LOST
            if not lost:
                self._refresh_faults()
            out = {}
            for name, s in self.servos.items():
                if lost or s.no_reply:
                    prev = s.last or self._state(s, fresh=False)
                    fault = ServoFault.BUS_LOST if lost else ServoFault.NO_REPLY
                    out[name] = ServoState(**{**prev.__dict__, "fault": fault, "fresh": False})
                    continue
                s.last = self._state(s, fresh=True)
                out[name] = s.last
            return out

    def _state(self, s: _SimServo, fresh: bool) -> ServoState:
        return ServoState(
            s.spec.name, s.spec.id, s.position, s.velocity, s.current, s.voltage, s.temperature,
            s.hardware_error, s.torque, s.fault, fresh, self.time,
        )

    def write_goals(self, goals: GoalsArg) -> WriteResult:
        with self._lock:
            applied, clamps = self.prepare_goals(goals)
            self._tick()
            self.counters["clamps"] += len(clamps)
            if self._status == BusStatus.LOST:
                return WriteResult({}, tuple(clamps), {j: "bus lost" for j in applied}, BusStatus.LOST)
            sent, skipped = {}, {}
            for name, value in applied.items():
                s = self.servos[name]
                if s.no_reply:
                    skipped[name] = "no reply"
                elif s.fault != ServoFault.OK:
                    skipped[name] = s.message or s.fault.value
                else:
                    s.goal = value
                    sent[name] = value
            self.counters["writes"] += 1
            return WriteResult(sent, tuple(clamps), skipped, self._bus_status())

    def _ready(self) -> bool:
        self._tick()
        return self._status != BusStatus.LOST

    def _servo_faults(self) -> Iterable[ServoFault]:
        return (s.fault for s in self.servos.values())

    def _set_torque(self, enabled: bool, specs: list[JointSpec]) -> CommandResult:
        self._refresh_faults()
        done, refused = [], {}
        for sp in specs:
            s = self.servos[sp.name]
            if s.no_reply:
                refused[sp.name] = "no reply"
                continue
            if enabled and s.fault != ServoFault.OK:
                refused[sp.name] = f"{s.message}: reboot first"
                continue
            if enabled and not s.torque:
                s.goal = 0.0 if sp.is_velocity else s.position  # hold: torque on never jumps
            s.torque = bool(enabled)
            done.append(sp.name)
        return CommandResult(tuple(done), refused)

    def _reboot(self, specs: list[JointSpec]) -> CommandResult:
        done, refused = [], {}
        for sp in specs:
            s = self.servos[sp.name]
            if s.no_reply:
                refused[sp.name] = "no reply"
                continue
            s.hardware_error = s.persistent
            if not s.hardware_error & HardwareError.OVERHEATING:
                s.temperature = AMBIENT_TEMPERATURE_C
            if not s.hardware_error & HardwareError.INPUT_VOLTAGE:
                s.voltage = self._nominal_v
            s.current = 0.0
            s.torque = False
            s.fault, s.message = ServoFault.OK, ""
            s.goal = 0.0 if sp.is_velocity else s.position
            self.counters["reboots"] += 1
            done.append(sp.name)
        self._refresh_faults()
        return CommandResult(tuple(done), refused)

    def health(self) -> BusHealth:
        with self._lock:
            servos = {
                name: ServoHealth(name, s.spec.id, s.fault, s.hardware_error, s.torque, s.message)
                for name, s in self.servos.items()
            }
            return BusHealth(self._bus_status(), self.url, servos, self._message, dict(self.counters))

    def close(self) -> None:
        with self._lock:
            self._status = BusStatus.CLOSED
