"""Static-only reconfiguration supervisor (paper: Conclusions; SPEC.md section 3).

The robot, not the UI, enforces that the legs and the arm move only while the base is stationary
(commanded twist zero and every measured wheel rate below ``stationary_wheel_rate`` for
``stationary_dwell_s``), and that drive commands wait while a leg or the arm is moving. It also
owns the cmd_vel watchdog, the latched e-stop and the straight-line guard (both legs near
(+90, -90) deg, where the robot loses control authority: port transit only).

Modes, decided each tick in this order:

- ESTOP: latched by :meth:`Supervisor.estop`, released only by :meth:`Supervisor.reset`.
- RECONFIGURING: a leg or arm target accepted and not yet reached (within ``reconfig_tolerance``).
- DRIVING: a non-zero twist is commanded.
- IDLE: twist zero and the wheels still for the dwell time (reconfiguration allowed).
- SETTLING: twist zero, the wheels not (yet) still for the dwell time.

Every command returns a :class:`Decision`; a refusal's reason is written for the operator.
A zero twist is always accepted (a joystick at rest sends them at 20 Hz; it asks for nothing to
move). The supervisor is not thread-safe and keeps no clock: ``now`` (seconds, monotonic) is
passed in, and ticks must not go back in time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from robot_agent.description import RobotDescription
from robot_agent.model.geometry import in_straight_line

ARM_JOINTS = ("arm_lift", "pan", "tilt")
ZERO_TWIST = (0.0, 0.0, 0.0)
ACCEPTED = "accepted"


class Mode(StrEnum):
    IDLE = "idle"
    DRIVING = "driving"
    SETTLING = "settling"
    RECONFIGURING = "reconfiguring"
    ESTOP = "estop"


@dataclass(frozen=True, slots=True)
class Decision:
    """The outcome of one command: ``reason`` is "accepted" or "refused: " and why."""

    command: str
    accepted: bool
    reason: str


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """The numbers the supervisor needs, in rad, rad/s and s (taken from the description)."""

    watchdog_s: float
    stationary_wheel_rate: float
    stationary_dwell_s: float
    reconfig_tolerance: float
    leg_limits: tuple[tuple[float, float], tuple[float, float]]
    arm_limits: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]  # lift, pan, tilt
    straight_line_guard: float
    max_speed: float  # m/s: a linear twist component beyond this is refused
    max_turn_rate: float  # rad/s: a yaw rate beyond this is refused

    @classmethod
    def from_description(cls, desc: RobotDescription) -> SupervisorConfig:
        c, lim = desc.control, desc.limits
        rad = math.radians
        return cls(
            watchdog_s=c.watchdog_s,
            stationary_wheel_rate=c.stationary_wheel_rate,
            stationary_dwell_s=c.stationary_dwell_s,
            reconfig_tolerance=c.reconfig_tolerance,
            leg_limits=((lim.leg_1.lo, lim.leg_1.hi), (lim.leg_2.lo, lim.leg_2.hi)),
            arm_limits=tuple((rad(r.lo), rad(r.hi)) for r in (lim.arm_lift_deg, lim.pan_deg, lim.tilt_deg)),  # type: ignore[arg-type]
            straight_line_guard=rad(lim.straight_line_guard_deg),
            # The turn rate at which the leg joints (l1 from the centre) move at the top speed.
            max_speed=lim.command_margin * lim.max_speed,
            max_turn_rate=lim.command_margin * lim.max_speed / desc.geometry.l1,
        )


@dataclass(frozen=True, slots=True)
class SupervisorOutput:
    """What the controller does this tick.

    ``stop``: command every actuator to zero (e-stop). Otherwise track ``twist`` (body frame,
    v_x, v_y, omega) and hold or move the legs to ``leg_targets``; ``arm_targets`` (lift, pan,
    tilt, rad) is None while no arm command has been accepted (the arm holds where it is).
    ``watchdog_fired`` is true on the tick the cmd_vel watchdog zeroed the twist.
    """

    mode: Mode
    twist: tuple[float, float, float]
    leg_targets: tuple[float, float]
    arm_targets: tuple[float, float, float] | None
    stop: bool
    stationary: bool
    watchdog_fired: bool
    port_transit: bool


def _deg(value: float) -> str:
    return f"{math.degrees(value):.1f}"


def _refused(command: str, why: str) -> Decision:
    return Decision(command, False, f"refused: {why}")


def _non_finite(names: tuple[str, ...], values: tuple[float, ...]) -> str | None:
    for name, value in zip(names, values, strict=True):
        if not math.isfinite(value):
            return f"{name} is {value}; commands must be finite numbers"
    return None


class Supervisor:
    """The reconfiguration state machine; O(1) per tick and per command."""

    __slots__ = (
        "_cfg", "_estop", "_port_transit", "_twist", "_twist_time", "_watchdog_active",
        "_measured", "_still_since", "_stationary", "_fastest_wheel", "_fastest_rate",
        "_legs", "_arm", "_leg_targets", "_arm_targets", "_legs_moving", "_arm_moving",
        "_last_tick", "_last_decision",
    )  # fmt: skip

    def __init__(self, config: SupervisorConfig) -> None:
        self._cfg = config
        self._estop = False
        self._port_transit = False
        self._twist: tuple[float, float, float] = ZERO_TWIST
        self._twist_time: float | None = None
        self._watchdog_active = False
        self._measured = False
        self._still_since: float | None = None
        self._stationary = False
        self._fastest_wheel = 0
        self._fastest_rate = 0.0
        self._legs: tuple[float, float] | None = None
        self._arm: tuple[float, float, float] | None = None
        self._leg_targets: tuple[float, float] | None = None
        self._arm_targets: tuple[float, float, float] | None = None
        self._legs_moving = False
        self._arm_moving = False
        self._last_tick: float | None = None
        self._last_decision: Decision | None = None

    @classmethod
    def from_description(cls, desc: RobotDescription) -> Supervisor:
        return cls(SupervisorConfig.from_description(desc))

    # --- state for status reports -------------------------------------------------------

    @property
    def config(self) -> SupervisorConfig:
        return self._cfg

    @property
    def mode(self) -> Mode:
        if self._estop:
            return Mode.ESTOP
        if self._legs_moving or self._arm_moving:
            return Mode.RECONFIGURING
        if self._twist != ZERO_TWIST:
            return Mode.DRIVING
        return Mode.IDLE if self._stationary else Mode.SETTLING

    @property
    def estop_latched(self) -> bool:
        return self._estop

    @property
    def port_transit(self) -> bool:
        return self._port_transit

    @property
    def leg_targets(self) -> tuple[float, float] | None:
        """The legs' accepted target (rad), or None before the first tick."""
        return self._leg_targets

    @property
    def watchdog_active(self) -> bool:
        """True while the twist is zero because the watchdog fired (until the next twist)."""
        return self._watchdog_active

    @property
    def last_decision(self) -> Decision | None:
        return self._last_decision

    def _decide(self, decision: Decision) -> Decision:
        self._last_decision = decision
        return decision

    # --- commands ----------------------------------------------------------------------

    def command_twist(self, now: float, vx: float, vy: float, wz: float) -> Decision:
        """cmd_vel: a body-frame twist (m/s, m/s, rad/s); feeds the watchdog."""
        name = "cmd_vel"
        _require_time(now)
        bad = _non_finite(("v_x", "v_y", "omega"), (vx, vy, wz)) or self._beyond_limits(vx, vy, wz)
        if bad:
            return self._decide(_refused(name, f"twist {bad}"))
        twist = (float(vx), float(vy), float(wz))
        if twist != ZERO_TWIST:
            if self._estop:
                return self._decide(_refused(name, "e-stop latched; reset to release"))
            moving = self._reconfig_in_progress()
            if moving:
                return self._decide(_refused(name, f"{moving}; drive commands wait until reconfiguration completes"))
        self._twist = twist
        self._twist_time = now
        self._watchdog_active = False
        return self._decide(Decision(name, True, ACCEPTED))

    def command_legs(self, now: float, phi1: float, phi2: float, *, port_transit: bool = False) -> Decision:
        """cmd_legs: leg joint targets (rad). ``port_transit`` allows the straight-line region
        for this command only (see :meth:`set_port_transit` for the standing mode)."""
        name = "cmd_legs"
        _require_time(now)
        if self._estop:
            return self._decide(_refused(name, "e-stop latched; reset to release"))
        bad = _non_finite(("leg_1 target", "leg_2 target"), (phi1, phi2))
        if bad:
            return self._decide(_refused(name, bad))
        target = (float(phi1), float(phi2))
        for j, (value, (lo, hi)) in enumerate(zip(target, self._cfg.leg_limits, strict=True)):
            if not lo <= value <= hi:
                return self._decide(
                    _refused(name, f"leg {j + 1} target {_deg(value)} deg is outside its joint limits "
                                   f"[{_deg(lo)}, {_deg(hi)}] deg")  # fmt: skip
                )
        guard = self._cfg.straight_line_guard
        if not (port_transit or self._port_transit) and in_straight_line(target[0], target[1], guard):
            return self._decide(
                _refused(
                    name,
                    f"target ({_deg(target[0])}, {_deg(target[1])}) deg is in the straight-line region "
                    f"(both legs within {_deg(guard)} deg of (90.0, -90.0) deg), where control is poor; "
                    "request port-transit mode to enter it",
                )
            )
        not_static = self._static_refusal(now)
        if not_static:
            return self._decide(_refused(name, not_static))
        self._leg_targets = target
        self._legs_moving = True
        return self._decide(Decision(name, True, ACCEPTED))

    def command_arm(
        self, now: float, arm_lift: float | None = None, pan: float | None = None, tilt: float | None = None
    ) -> Decision:
        """cmd_arm: arm targets (rad); a joint left None keeps its current target (or position)."""
        name = "cmd_arm"
        _require_time(now)
        if self._estop:
            return self._decide(_refused(name, "e-stop latched; reset to release"))
        given = (arm_lift, pan, tilt)
        current = self._arm_targets if self._arm_targets is not None else self._arm
        if current is None and any(v is None for v in given):
            return self._decide(_refused(name, "arm position not known yet; give all of arm_lift, pan and tilt"))
        target = tuple(float(v) if v is not None else current[i] for i, v in enumerate(given))  # type: ignore[index]
        bad = _non_finite(tuple(f"{j} target" for j in ARM_JOINTS), target)
        if bad:
            return self._decide(_refused(name, bad))
        for joint, value, (lo, hi) in zip(ARM_JOINTS, target, self._cfg.arm_limits, strict=True):
            if not lo <= value <= hi:
                return self._decide(
                    _refused(
                        name, f"{joint} target {_deg(value)} deg is outside its limits [{_deg(lo)}, {_deg(hi)}] deg"
                    )
                )
        not_static = self._static_refusal(now)
        if not_static:
            return self._decide(_refused(name, not_static))
        self._arm_targets = target  # type: ignore[assignment]
        self._arm_moving = True
        return self._decide(Decision(name, True, ACCEPTED))

    def set_port_transit(self, enabled: bool) -> Decision:
        """Standing port-transit mode: leg targets in the straight-line region are allowed."""
        self._port_transit = bool(enabled)
        return self._decide(Decision("port_transit", True, ACCEPTED))

    def estop(self) -> Decision:
        """Latch the e-stop: everything stops now; pending targets are dropped."""
        self._estop = True
        self._stop_everything()
        return self._decide(Decision("estop", True, ACCEPTED))

    def reset(self) -> Decision:
        """Release the e-stop. Nothing restarts: twist zero, legs held where they are."""
        self._estop = False
        self._stop_everything()
        return self._decide(Decision("estop_reset", True, ACCEPTED))

    def _stop_everything(self) -> None:
        self._twist = ZERO_TWIST
        self._watchdog_active = False
        self._legs_moving = False
        self._arm_moving = False
        self._leg_targets = self._legs
        self._arm_targets = None

    # --- the tick ------------------------------------------------------------------------

    def tick(
        self,
        now: float,
        wheel_rates: tuple[float, ...] | list[float],
        legs: tuple[float, ...] | list[float],
        arm: tuple[float, ...] | list[float] | None = None,
    ) -> SupervisorOutput:
        """Advance the state machine with this tick's measurements (rad/s, rad, rad).

        Non-finite measurements are never "still" and never "arrived": the base then counts as
        moving and a reconfiguration does not complete.
        """
        _require_time(now)
        if self._last_tick is not None and now < self._last_tick:
            raise ValueError(f"supervisor time went backwards: {now} after {self._last_tick}")
        self._last_tick = now
        if len(wheel_rates) != 4 or len(legs) != 2 or (arm is not None and len(arm) != 3):
            raise ValueError("tick needs 4 wheel rates, 2 leg angles and 3 arm angles (or no arm)")
        cfg = self._cfg
        self._legs = (float(legs[0]), float(legs[1]))
        if arm is not None:
            self._arm = (float(arm[0]), float(arm[1]), float(arm[2]))
        if self._leg_targets is None:
            self._leg_targets = self._legs  # hold where the legs are found

        fired = False
        if (
            self._twist != ZERO_TWIST
            and self._twist_time is not None
            and now - self._twist_time > cfg.watchdog_s
        ):
            self._twist = ZERO_TWIST
            self._watchdog_active = True
            fired = True

        # Stationarity: every wheel below the threshold, twist zero, for the dwell time.
        fastest, fastest_rate, wheels_still = 0, 0.0, True
        for i in range(4):
            mag = abs(wheel_rates[i])
            if not mag < cfg.stationary_wheel_rate:  # NaN is never still
                wheels_still = False
            if mag > fastest_rate or mag != mag:  # a NaN wins and stays, so the reason shows it
                fastest, fastest_rate = i, mag
        self._fastest_wheel, self._fastest_rate = fastest, float(fastest_rate)
        self._measured = True
        if wheels_still and self._twist == ZERO_TWIST:
            if self._still_since is None:
                self._still_since = now
            self._stationary = now - self._still_since >= cfg.stationary_dwell_s
        else:
            self._still_since = None
            self._stationary = False

        tol = cfg.reconfig_tolerance
        if self._legs_moving:
            t = self._leg_targets
            if abs(self._legs[0] - t[0]) <= tol and abs(self._legs[1] - t[1]) <= tol:
                self._legs_moving = False
        if (
            self._arm_moving and self._arm is not None and self._arm_targets is not None
            and all(abs(m - t) <= tol for m, t in zip(self._arm, self._arm_targets, strict=True))
        ):
            self._arm_moving = False

        stop = self._estop
        return SupervisorOutput(
            mode=self.mode,
            twist=ZERO_TWIST if stop else self._twist,
            leg_targets=self._legs if stop else self._leg_targets,
            arm_targets=None if stop else self._arm_targets,
            stop=stop,
            stationary=self._stationary,
            watchdog_fired=fired,
            port_transit=self._port_transit,
        )

    # --- helpers -------------------------------------------------------------------------

    def _beyond_limits(self, vx: float, vy: float, wz: float) -> str | None:
        """Why a (finite) twist is too large to be a real request, or None. Comparisons only: no
        arithmetic on a value that might overflow."""
        cfg = self._cfg
        for label, value, limit, unit in (
            ("v_x", vx, cfg.max_speed, "m/s"),
            ("v_y", vy, cfg.max_speed, "m/s"),
            ("omega", wz, cfg.max_turn_rate, "rad/s"),
        ):
            if not -limit <= value <= limit:
                return f"{label} {value:.3g} {unit} is beyond the robot's {limit:.2f} {unit} command limit"
        return None

    def _reconfig_in_progress(self) -> str | None:
        """Why driving must wait, or None."""
        if self._legs_moving and self._leg_targets is not None:
            if self._legs is None:
                return "legs are moving to their target"
            errors = [abs(m - t) for m, t in zip(self._legs, self._leg_targets, strict=True)]
            j = 0 if errors[0] >= errors[1] else 1
            return (
                f"legs are moving to their target (leg {j + 1} at {_deg(self._legs[j])} deg, "
                f"target {_deg(self._leg_targets[j])} deg)"
            )
        if self._arm_moving:
            return "arm is moving to its target"
        return None

    def _static_refusal(self, now: float) -> str | None:
        """Why the base does not count as stationary for a leg or arm command, or None.

        A reconfiguration already under way keeps the base static (twist commands are refused and
        the wheel rates are those the leg motion needs), so a new target is allowed then.
        """
        if self._legs_moving or self._arm_moving:
            return None
        if self._twist != ZERO_TWIST:
            vx, vy, wz = self._twist
            return (
                f"base is commanded to move (twist v_x {vx:.2f} m/s, v_y {vy:.2f} m/s, omega {wz:.2f} rad/s); "
                "stop before reconfiguring"
            )
        if not self._measured:
            return "wheel rates not measured yet; wait for the base to report it is still"
        if self._still_since is None:
            return (
                f"base is moving (wheel {self._fastest_wheel + 1} at {self._fastest_rate:.2f} rad/s); "
                "stop before reconfiguring"
            )
        still_for = now - self._still_since
        if still_for < self._cfg.stationary_dwell_s:
            return (
                f"base has been still for only {max(still_for, 0.0):.2f} s; reconfiguration needs "
                f"{self._cfg.stationary_dwell_s:.2f} s still"
            )
        return None


def _require_time(now: float) -> None:
    if not math.isfinite(now):
        raise ValueError(f"supervisor time must be finite, got {now}")
