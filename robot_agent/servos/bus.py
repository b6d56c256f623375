"""The servo layer's one small interface, its types, goal limits, and the bus factory.

A :class:`ServoBus` reads every servo's state, writes goals, switches torque, reboots servos and
reports its health. Goals and states are in joint units: rad and rad/s at the joint (after the
gearing), A, V, degC. Two implementations: :class:`~robot_agent.servos.dynamixel.DynamixelBus`
(the real bus, through the vendor SDK) and :class:`~robot_agent.servos.sim.SimServoBus` (in
process). :func:`open_bus` picks one from a URL: ``sim`` or ``dynamixel:/dev/ttyUSB0[?baud=N]``.
What every bus does the same way is here: goal validation and clamping, the bus status from the
servos' faults, and the refusal of torque and reboot commands while the bus is down.

The arm lift is a linear actuator, not a Dynamixel (SPEC section 5): it is not on this bus.

Goal semantics: a velocity-mode joint (the wheels) takes a rate in rad/s; a position-mode joint
(legs, pan, tilt) takes an angle in rad. A goal outside the description's limits is clamped and the
clamp is returned in :class:`WriteResult`; a NaN or infinite goal raises :class:`GoalError` and
nothing at all is sent.
"""

from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum
from types import MappingProxyType
from typing import Any
from urllib.parse import parse_qs

from robot_agent.description import DescriptionError, RobotDescription, load_description
from robot_agent.servos.dynamixel.protocol import HardwareError


class OperatingMode(IntEnum):
    """XM430 Operating Mode (register value). The description's joints use velocity, position and
    extended position; the rest are what else the servo accepts."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


class ServoFault(StrEnum):
    OK = "ok"
    HARDWARE_ERROR = "hardware_error"  # the servo reported a hardware error: torqued off until reboot
    NO_REPLY = "no_reply"  # the servo stopped answering (the rest of the bus still does)
    BUS_LOST = "bus_lost"  # the whole bus is gone
    WRONG_MODEL = "wrong_model"  # something else answers at this ID
    CONFIG_ERROR = "config_error"  # it refused the configuration the description asks for


class BusStatus(StrEnum):
    OK = "ok"
    DEGRADED = "degraded"  # connected, but at least one servo is faulted
    LOST = "lost"  # port gone or no servo answers: every actuator put in its safe state
    CLOSED = "closed"


class ServoError(Exception):
    """Base of the servo layer's errors; messages are one line."""


class BusUrlError(ServoError, ValueError):
    pass


class GoalError(ServoError, ValueError):
    """A goal that cannot be sent at all (not a number, or an unknown joint)."""


class ServoTimeoutError(ServoError):
    """A servo did not answer within the timeout, after the bounded retries. (Deliberately not a
    TimeoutError: that is an OSError, and OSError here means the port itself failed.)"""


class ServoCommandError(ServoError):
    """A servo answered a command with an error status."""


@dataclass(frozen=True)
class JointSpec:
    """One servo joint with its limits, all from the description."""

    name: str
    id: int
    mode: OperatingMode
    gear: float
    goal_lo: float  # rad/s for velocity-mode joints, rad otherwise
    goal_hi: float
    rate_limit: float  # rad/s at the joint

    @property
    def is_velocity(self) -> bool:
        return self.mode == OperatingMode.VELOCITY

    @property
    def unit(self) -> str:
        return "rad/s" if self.is_velocity else "rad"


def joint_specs(desc: RobotDescription) -> tuple[JointSpec, ...]:
    """Limits per servo joint: wheels from ``wheel_rate_limit``; legs from ``limits.leg_1/2`` and
    ``leg_rate``; pan and tilt from ``limits.pan_deg/tilt_deg`` and ``pan_tilt_rate_deg``."""
    lim = desc.limits
    specs = []
    for j in desc.servos.joints:
        mode = OperatingMode(j.mode)
        if mode == OperatingMode.VELOCITY:
            w = desc.wheel_rate_limit
            lo, hi, rate = -w, w, w
        elif j.name in ("leg_1", "leg_2"):
            r = getattr(lim, j.name)
            lo, hi, rate = r.lo, r.hi, lim.leg_rate
        elif j.name in ("pan", "tilt"):
            r = getattr(lim, f"{j.name}_deg")
            lo, hi, rate = math.radians(r.lo), math.radians(r.hi), math.radians(lim.pan_tilt_rate_deg)
        else:
            raise DescriptionError(
                f"servos.joints: no limits in the description for position joint {j.name!r}"
            )
        specs.append(JointSpec(j.name, j.id, mode, j.gear, lo, hi, rate))
    return tuple(specs)


@dataclass(frozen=True)
class JointGoal:
    name: str
    value: float


@dataclass(frozen=True)
class Clamp:
    """A goal that was outside its limit and was sent clamped."""

    joint: str
    requested: float
    applied: float
    lo: float
    hi: float
    unit: str

    def __str__(self) -> str:
        return (
            f"{self.joint} goal {self.requested:.4g} {self.unit} clamped to {self.applied:.4g} {self.unit} "
            f"(limits [{self.lo:.4g}, {self.hi:.4g}])"
        )


@dataclass(frozen=True)
class ServoState:
    """One servo's present state in joint units."""

    name: str
    id: int
    position: float  # rad at the joint
    velocity: float  # rad/s at the joint
    current: float  # A
    voltage: float  # V
    temperature: float  # degC
    hardware_error: HardwareError
    torque: bool
    fault: ServoFault
    fresh: bool  # read this cycle (False: last known value, e.g. bus lost or no reply)
    stamp: float  # time.monotonic() (or sim time) of the reading


@dataclass(frozen=True)
class WriteResult:
    sent: Mapping[str, float]  # joint -> goal as sent (after clamping), joint units
    clamped: tuple[Clamp, ...] = ()
    skipped: Mapping[str, str] = field(default_factory=dict)  # joint -> reason it was not sent
    status: BusStatus = BusStatus.OK

    @property
    def reports(self) -> list[str]:
        return [str(c) for c in self.clamped] + [f"{j}: {why}" for j, why in self.skipped.items()]


@dataclass(frozen=True)
class CommandResult:
    done: tuple[str, ...]
    refused: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ServoHealth:
    name: str
    id: int
    fault: ServoFault
    hardware_error: HardwareError
    torque: bool
    message: str = ""


@dataclass(frozen=True)
class BusHealth:
    status: BusStatus
    url: str
    servos: Mapping[str, ServoHealth]
    message: str = ""
    counters: Mapping[str, int] = field(default_factory=dict)

    @property
    def faults(self) -> list[str]:
        out = [f"bus: {self.message}"] if self.status == BusStatus.LOST and self.message else []
        faulted = (h for h in self.servos.values() if h.fault != ServoFault.OK)
        out += [f"{h.name}: {h.message or h.fault.value}" for h in faulted]
        return out


GoalsArg = Mapping[str, float] | Iterable[JointGoal]


class ServoBus(ABC):
    """Interface of a servo bus; see the module docstring for units and semantics.

    A subclass keeps ``_status`` and ``_message`` (why the bus is LOST) up to date, and provides
    :meth:`_ready`, :meth:`_servo_faults`, :meth:`_set_torque` and :meth:`_reboot`; the rest of the
    command path is here.
    """

    url: str = ""

    def __init__(self, desc: RobotDescription) -> None:
        self.desc = desc
        self.specs: Mapping[str, JointSpec] = MappingProxyType({s.name: s for s in joint_specs(desc)})
        self.joints: tuple[str, ...] = tuple(self.specs)
        self._lock = threading.RLock()
        self._status = BusStatus.OK
        self._message = ""

    # -- the interface -------------------------------------------------------------------------

    @abstractmethod
    def read_all(self) -> dict[str, ServoState]:
        """Every servo's present state (never raises for bus trouble: see ``fault``/``fresh``)."""

    @abstractmethod
    def write_goals(self, goals: GoalsArg) -> WriteResult:
        """Send goals (rad/s for wheels, rad for the rest); clamps are reported, NaN refused."""

    def set_torque(self, enabled: bool, joints: Iterable[str] | None = None) -> CommandResult:
        """Torque on or off (all joints by default). A faulted servo is refused torque on."""
        specs = self.select(joints)
        with self._lock:
            if not self._ready():
                return self._refuse_all(specs)
            return self._set_torque(enabled, specs)

    def reboot(self, joints: Iterable[str] | None = None) -> CommandResult:
        """Reboot servos: the only way to clear a hardware-error fault. Torque is off after."""
        specs = self.select(joints)
        with self._lock:
            if not self._ready():
                return self._refuse_all(specs)
            return self._reboot(specs)

    @abstractmethod
    def health(self) -> BusHealth:
        """Snapshot of the bus status, per-servo faults and counters."""

    def take_events(self) -> list[str]:
        """One-line events since the last call (e.g. a servo that stopped by its own Bus
        Watchdog), oldest first, and forget them. Cheap: meant to be called every tick."""
        return []

    def close(self) -> None:  # noqa: B027 - a default: not every bus has something to release
        pass

    def __enter__(self) -> ServoBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what a bus provides -------------------------------------------------------------------

    @abstractmethod
    def _ready(self) -> bool:
        """Called with the lock held before a command: bring the bus up to date (advance a
        simulation, retry a lost port when due). False: it cannot take commands now."""

    @abstractmethod
    def _servo_faults(self) -> Iterable[ServoFault]:
        """The present fault of every servo."""

    @abstractmethod
    def _set_torque(self, enabled: bool, specs: list[JointSpec]) -> CommandResult:
        """:meth:`set_torque` on a bus that is :meth:`_ready`, lock held."""

    @abstractmethod
    def _reboot(self, specs: list[JointSpec]) -> CommandResult:
        """:meth:`reboot` on a bus that is :meth:`_ready`, lock held."""

    # -- shared helpers ------------------------------------------------------------------------

    def _bus_status(self) -> BusStatus:
        """LOST or CLOSED as the bus says; else DEGRADED while any servo is faulted, else OK."""
        if self._status in (BusStatus.LOST, BusStatus.CLOSED):
            return self._status
        if any(f != ServoFault.OK for f in self._servo_faults()):
            return BusStatus.DEGRADED
        return BusStatus.OK

    def _refuse_all(self, specs: Iterable[JointSpec]) -> CommandResult:
        return CommandResult((), {sp.name: f"bus {self._status.value}" for sp in specs})

    def select(self, joints: Iterable[str] | None) -> list[JointSpec]:
        if joints is None:
            return list(self.specs.values())
        if isinstance(joints, str):
            joints = [joints]
        out = []
        for name in joints:
            if name not in self.specs:
                raise GoalError(f"unknown servo joint {name!r} (known: {', '.join(self.joints)})")
            out.append(self.specs[name])
        return out

    def prepare_goals(self, goals: GoalsArg) -> tuple[dict[str, float], list[Clamp]]:
        """Validate every goal first (so a bad one sends nothing), then clamp to the limits."""
        items = goals.items() if isinstance(goals, Mapping) else ((g.name, g.value) for g in goals)
        pairs: list[tuple[JointSpec, float]] = []
        for name, value in items:
            if name not in self.specs:
                raise GoalError(f"unknown servo joint {name!r} (known: {', '.join(self.joints)})")
            spec = self.specs[name]
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise GoalError(f"goal for {name} is not a number: {value!r}") from None
            if not math.isfinite(v):
                raise GoalError(f"goal for {name} is {v}: refused, nothing sent")
            pairs.append((spec, v))
        applied: dict[str, float] = {}
        clamps: list[Clamp] = []
        for spec, v in pairs:
            c = min(max(v, spec.goal_lo), spec.goal_hi)
            if c != v:
                clamps.append(Clamp(spec.name, v, c, spec.goal_lo, spec.goal_hi, spec.unit))
            applied[spec.name] = c
        return applied, clamps


# -- the factory ---------------------------------------------------------------------------------

URL_FORMS = "'sim' or 'dynamixel:/dev/ttyUSB0[?baud=1000000]'"


@dataclass(frozen=True)
class BusUrl:
    kind: str  # "sim" | "dynamixel"
    port: str | None = None
    baud: int | None = None


def parse_bus_url(url: str) -> BusUrl:
    """Parse ``sim`` or ``dynamixel:PATH[?baud=N]``; anything else is a one-line :class:`BusUrlError`."""
    text = (url or "").strip()
    if text == "sim":
        return BusUrl("sim")
    scheme, sep, rest = text.partition(":")
    if scheme != "dynamixel" or not sep:
        raise BusUrlError(f"bad servo bus {url!r}: expected {URL_FORMS}")
    path, _, query = rest.partition("?")
    if path.startswith("//"):
        path = path[2:]
    if not path:
        raise BusUrlError(f"bad servo bus {url!r}: no serial port path (expected {URL_FORMS})")
    baud = None
    if query:
        try:
            params = parse_qs(query, strict_parsing=True)
        except ValueError:
            raise BusUrlError(f"bad servo bus {url!r}: cannot parse options {query!r}") from None
        unknown = sorted(set(params) - {"baud"})
        if unknown:
            raise BusUrlError(f"bad servo bus {url!r}: unknown option {unknown[0]!r} (only 'baud')")
        raw = params["baud"][-1]
        if not raw.isdigit() or int(raw) <= 0:
            raise BusUrlError(f"bad servo bus {url!r}: baud must be a positive integer, got {raw!r}")
        baud = int(raw)
    return BusUrl("dynamixel", path, baud)


def open_bus(url: str, desc: RobotDescription | None = None, **kwargs: Any) -> ServoBus:
    """Open the servo bus named by ``url`` (see :func:`parse_bus_url`).

    A Dynamixel port that is absent or silent does not raise: the bus starts LOST, reports why in
    :meth:`ServoBus.health`, and connects when the port appears.
    """
    desc = desc or load_description()
    spec = parse_bus_url(url)
    if spec.kind == "sim":
        from robot_agent.servos.sim import SimServoBus

        return SimServoBus(desc, realtime=kwargs.pop("realtime", True), **kwargs)
    from robot_agent.servos.dynamixel.driver import DynamixelBus

    return DynamixelBus(desc, spec.port or "", baud=spec.baud, **kwargs)
