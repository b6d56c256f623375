"""The port-transit assistant (paper: port entry; SPEC 3) as a pure state machine: no I/O, no clock.

Frames and units: odom (F_I) and F_b as in SPEC 1; the port axis frame of
robot_agent.model.port_finder (``a`` along the axis from the wall's entry face, ``l`` to its
left); m, rad, s. Twists are body-frame (v_x, v_y, omega), as cmd_vel.

The steps, in order (:class:`Step`); any of them may end the assist with a reason:

- find: the base still, the front LiDAR's scans (port_finder.find_port) until ``FIND_SCANS`` agree;
- align: drive, legs as they are, onto the port axis facing along it, where folding the front leg
  clears the wall;
- fold: lower the arm (lowered, the head is the 0.13 m of Table I and passes; raised it would not)
  and fold the front leg: L, (0, -90) deg;
- approach: refine the axis head-on from the folded leg's end, then drive along the axis until the
  robot's front is ``STANDOFF_M`` from the wall;
- straighten: port-transit mode on, the rear leg back to the straight line (90, -90) deg, at the wall
  (the wheels still outside: a reconfiguration moves the base by millimetres);
- pass: drive through under feedback on the axis; the LiDAR, out ahead in the channel, sees where the
  channel's sides end (the wall's far face); stop once the rear leg can open clear of it;
- open: with nothing in the legs' sweeps, the legs to U (0, 0); port-transit mode off;
- done.

Driving is the paper's law with the reference on the axis (x_c' = x_d' + K_p (x_d - x), the gains
of ``control.kp``), sent as a twist every tick, so the agent's controller, limit scaling, watchdog
and static-only supervisor all stay in force; forward speed is held back until every wheel is
within ``GO_M`` of the axis (the 3D clearance of a wheel in the round port is ~2 mm). Leg and arm
targets are asked for once, and only while the supervisor reports the base still (idle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.frames import wrap_angle
from robot_agent.model.geometry import STRAIGHT_LINE, outline
from robot_agent.model.port_finder import PlanarScan, PortAxis, PortFinding, PortSpec, TunnelView

# The paper's configurations for the port (rad): L with the front leg folded forward, and U.
LEGS_L = (0.0, -math.pi / 2)
LEGS_U = (0.0, 0.0)
# Speeds (m/s, rad/s) of the assistant's driving.
ALIGN_SPEED = 0.15
APPROACH_SPEED = 0.08
PASS_SPEED = 0.12
LATERAL_SPEED = 0.05
TURN_RATE = 0.3
# Arrival at an align or approach pose (m, rad).
ARRIVED_M = 0.003
ARRIVED_RAD = math.radians(0.3)
# Forward speed is full with every wheel within GO_M of the axis, zero beyond STOP_M (m).
GO_M = 0.0005
STOP_M = 0.0015
# Clearances (m): the front leg's fold from the wall, the robot's front from the wall at the
# straighten step, the rear leg's sweep beyond the far face, the corridor ahead checked for obstacles.
FOLD_MARGIN_M = 0.10
STANDOFF_M = 0.03
CLEAR_MARGIN_M = 0.05
CORRIDOR_MARGIN_M = 0.05
# Finding: this many agreeing scans; a scan this far (m, rad) from the others is not the port.
FIND_SCANS = 5
REFINE_SCANS = 10
# Off the pre-fold axis by more than this after the fold, the robot faces the port again before the
# head-on scans (m, rad): 6 deg off at the approach's stand-off, the channel shows no gap at all.
REFACE_M = 0.01
REFACE_RAD = math.radians(1.5)
GATE_M = 0.02
GATE_RAD = math.radians(2.0)
FUSED_SCANS = 30
# No port seen (or only scans that disagree) this long while it should be in view: lost (s).
LOST_S = 3.0
# Commanded forward but less than STALL_M along the axis in STALL_S: blocked (m, s).
STALL_M = 0.005
STALL_S = 2.0
# Odometry drift allowed between two looks at the channel from its mouth (m, rad), and the least
# uncertainty granted to the fused axis' direction (rad).
TUNNEL_DRIFT_M = 0.0002
MIN_TUNNEL_POINTS = 40  # returns on the channel's sides that make a view of it
TUNNEL_TURN_DRIFT = math.radians(0.005)
MIN_TURN_SIGMA = math.radians(0.01)
# Give up the pass if the channel's far end has not been seen this far past the entry face (m).
MAX_PASS_M = 3.0


class Step(StrEnum):
    FIND = "find"
    ALIGN = "align"
    FOLD = "fold"
    APPROACH = "approach"
    STRAIGHTEN = "straighten"
    PASS = "pass"
    OPEN = "open"
    DONE = "done"


# How long each step may take (s).
STEP_TIMEOUT_S = {Step.FIND: 5.0, Step.ALIGN: 60.0, Step.FOLD: 20.0, Step.APPROACH: 40.0,
                  Step.STRAIGHTEN: 20.0, Step.PASS: 60.0, Step.OPEN: 20.0}
STILL = "idle"  # the supervisor's mode when the base is still (robot_agent.control.supervisor)
RECONFIGURING = "reconfiguring"


@dataclass(frozen=True, slots=True)
class TransitConfig:
    """The robot's numbers the assistant needs (from the description), in m and rad."""

    kp: tuple[float, float, float]  # the feedback law's gains for p_x, p_y, theta
    legs_l: tuple[float, float]
    legs_straight: tuple[float, float]
    legs_u: tuple[float, float]
    arm_lowered: float
    tolerance: float  # a joint this close to its target has arrived
    l1: float
    sweep_radius: tuple[float, float]  # each leg's farthest point from its joint
    front_reach_l: float  # F_b to the robot's front in L
    half_width_straight: float  # half the straight line's plan width
    front_reach_straight: float  # F_b to the robot's front in the straight line
    wheel_reach: float  # the farthest wheel from F_b in the straight line (the lever of a yaw error)
    leg_half_width: float  # half the widest part of a leg across it (a wheel's length)
    port: PortSpec

    @classmethod
    def from_description(cls, desc: RobotDescription) -> TransitConfig:
        g = desc.geometry
        end = g.l3 + g.counter_mass_offset

        def corners(phi1: float, phi2: float, names: tuple[str, ...] | None = None) -> np.ndarray:
            return np.vstack([r.corners() for r in outline(desc, phi1, phi2) if names is None or r.name in names])

        joints = np.array([[-g.l1, 0.0], [g.l1, 0.0]])
        parts = (("leg_1", "wheel_1", "wheel_2"), ("leg_2", "wheel_3", "wheel_4"))
        sweep = tuple(max(float(np.max(np.linalg.norm(corners(0.0, 0.0, parts[j]) - joints[j], axis=1))), end)
                      for j in range(2))
        at_l, straight = corners(*LEGS_L), corners(*STRAIGHT_LINE)
        return cls(
            kp=(desc.control.kp[0], desc.control.kp[1], desc.control.kp[2]),
            legs_l=LEGS_L, legs_straight=STRAIGHT_LINE, legs_u=LEGS_U,
            arm_lowered=math.radians(desc.limits.arm_lift_deg.lo),
            tolerance=desc.control.reconfig_tolerance,
            l1=g.l1,
            sweep_radius=sweep,  # type: ignore[arg-type]
            front_reach_l=max(float(at_l[:, 0].max()), g.l1 + end),
            half_width_straight=float(np.abs(straight[:, 1]).max()),
            front_reach_straight=max(float(straight[:, 0].max()), g.l1 + end),
            wheel_reach=g.l1 + g.l3,
            leg_half_width=max(g.wheel_length, g.tube_width) / 2,
            port=PortSpec.from_description(desc),
        )


@dataclass(frozen=True, slots=True)
class Inputs:
    """What the agent measured this tick."""

    now: float  # s
    x: np.ndarray  # pose [p_x, p_y, theta, phi_1, phi_2] in odom
    mode: str  # the supervisor's mode ("idle" when the base is still)
    arm_lift: float  # rad
    contacts: tuple[str, ...] = ()  # solids the robot touches (the simulator's physics; none on hardware)


@dataclass(frozen=True, slots=True)
class Command:
    """What the agent's controllers take this tick: a twist always (zero holds still), and leg
    targets, an arm-lift target and the port-transit mode when they change."""

    twist: tuple[float, float, float] = (0.0, 0.0, 0.0)
    legs: tuple[float, float] | None = None
    arm_lift: float | None = None
    port_transit: bool | None = None


def axis_twist(x: np.ndarray, axis: PortAxis, a_target: float, kp: tuple[float, float, float],
               speed: float, gate: float = 1.0,
               forward_only: bool = False) -> tuple[tuple[float, float, float], float, float, float]:
    """The body twist that brings F_b onto the axis at ``a_target``, facing along it: the feedback
    law with the reference on the axis, clamped to ``speed`` along (never back with
    ``forward_only``), LATERAL_SPEED across and TURN_RATE; ``gate`` (0..1) scales the speed
    along. Also the errors (e_a, e_l, e_theta) in m and rad."""
    a, lat = (float(v) for v in axis.frame(x[:2]))
    e_a, e_l, e_th = a_target - a, -lat, wrap_angle(axis.yaw - float(x[2]))
    v_a = min(max(kp[0] * e_a, 0.0 if forward_only else -speed), speed) * gate
    v_l = min(max(kp[1] * e_l, -LATERAL_SPEED), LATERAL_SPEED)
    omega = min(max(kp[2] * e_th, -TURN_RATE), TURN_RATE)
    v = v_a * axis.direction + v_l * axis.left
    c, s = math.cos(float(x[2])), math.sin(float(x[2]))
    return (c * v[0] + s * v[1], -s * v[0] + c * v[1], omega), e_a, e_l, e_th


def in_sweep(points: np.ndarray, joint: np.ndarray, start: float, end: float, radius: float,
             half_width: float) -> np.ndarray:
    """Which odom points (m) lie where a leg of ``half_width`` will sweep about its joint (odom),
    from leg direction ``start`` to ``end`` (odom yaws, rad), within ``radius``. Where the leg is
    now is left out (a real LiDAR sees the leg itself there)."""
    rel = np.asarray(points, dtype=float).reshape(-1, 2) - joint
    dist = np.linalg.norm(rel, axis=1)
    span = wrap_angle(end - start)
    ang = np.remainder(np.arctan2(rel[:, 1], rel[:, 0]) - start + math.pi, 2 * math.pi) - math.pi
    ang *= 1.0 if span >= 0 else -1.0
    margin = np.arcsin(np.clip(half_width / np.maximum(dist, 1e-9), 0.0, 1.0))
    return (dist <= radius) & (ang > margin) & (ang <= abs(span) + margin)


@dataclass(slots=True)
class AxisFusion:
    """The port axis from many findings: the weighted mean of their offsets across a reference
    axis (weights 1 / sigma^2) and the mean of their directions; a finding farther than GATE_M or
    GATE_RAD from the fused axis is not the port and is set aside."""

    findings: list[tuple[float, float, float]] = field(default_factory=list)  # (l, yaw diff, weight)
    reference: PortAxis | None = None
    rejected_since: float | None = None
    # Variances of the fused axis across itself (m^2) and of its direction (rad^2) once the
    # channel has been measured from its mouth (0 before).
    variance: float = 0.0
    turn_variance: float = 0.0

    def add(self, now: float, axis: PortAxis, sigma: float) -> bool:
        if self.reference is None:
            self.reference = axis
        lat = float(self.reference.frame(axis.point)[1])
        turn = wrap_angle(axis.yaw - self.reference.yaw)
        fused = self.axis
        if fused is not None and (abs(float(fused.frame(axis.point)[1])) > GATE_M
                                  or abs(wrap_angle(axis.yaw - fused.yaw)) > GATE_RAD):
            self.rejected_since = self.rejected_since if self.rejected_since is not None else now
            return False
        self.rejected_since = None
        self.findings.append((lat, turn, 1.0 / max(sigma, 1e-4) ** 2))
        del self.findings[:-FUSED_SCANS]
        return True

    @property
    def sigma(self) -> float:
        """1 sigma of the fused axis across itself (m)."""
        if not self.findings:
            return math.inf
        return 1.0 / math.sqrt(sum(f[2] for f in self.findings))

    @property
    def turn_sigma(self) -> float:
        """1 sigma of the fused axis' direction (rad): the spread of the findings' over their number."""
        n = len(self.findings)
        if n < 2:
            return GATE_RAD
        return max(float(np.std([f[1] for f in self.findings])) / math.sqrt(n), MIN_TURN_SIGMA)

    def measure(self, view: TunnelView) -> None:
        """The channel seen from its mouth (``view``, in the fused axis' frame): Kalman updates of
        the axis across itself and of its direction, odometry drift allowed between two views."""
        if self.reference is None or view.offset is None or view.turn is None:
            return
        prior = (self.variance or self.sigma**2) + TUNNEL_DRIFT_M**2
        gain = prior / (prior + view.offset_sigma**2)
        turn_prior = (self.turn_variance or self.turn_sigma**2) + TUNNEL_TURN_DRIFT**2
        turn_gain = turn_prior / (turn_prior + view.turn_sigma**2)
        self.reference = self.reference.shifted(gain * view.offset, turn_gain * view.turn)
        self.variance = (1.0 - gain) * prior
        self.turn_variance = (1.0 - turn_gain) * turn_prior

    @property
    def axis(self) -> PortAxis | None:
        if self.reference is None or not self.findings:
            return None
        f = np.array(self.findings)
        lat = float(np.sum(f[:, 0] * f[:, 2]) / np.sum(f[:, 2]))
        turn = float(np.mean(f[:, 1]))
        return self.reference.shifted(lat, turn)


class PortTransit:
    """The assistant: :meth:`tick` each control tick, :meth:`on_scan` with each front scan."""

    def __init__(self, config: TransitConfig, now: float) -> None:
        self.cfg = config
        self.started = now
        self.step = Step.FIND
        self.step_started = now
        self.detail = ""
        self.ended: str | None = None  # "done", "failed", "cancelled" once over
        self.reason = ""
        self.fusion = AxisFusion()
        self.head_on = 0  # findings since the fold
        self.prior: PortAxis | None = None  # the axis as the scans gave it before the fold
        self._refacing = False
        self.last_finding = PortFinding(None, 0.0, "no scan yet")
        self.last_seen = now
        self.far: float | None = None  # the channel's far end along the axis (m)
        self.points = np.zeros((0, 2))  # the newest scan's returns in odom
        self.blocked = ""
        self._issued = False
        self._progress: tuple[float, float] | None = None  # (time, a) of the last progress
        self._t = now

    # -- status -------------------------------------------------------------------------------------

    @property
    def active(self) -> bool:
        return self.ended is None

    @property
    def elapsed(self) -> float:
        return self._t - self.started

    def status(self) -> str:
        """The step, or how the assist ended: see mirrax_msgs/RobotStatus assist_step."""
        if self.ended == "done":
            return f"done: in {self.elapsed:.1f} s"
        if self.ended is not None:
            return f"{self.ended}: {self.step.value}: {self.reason}"
        return f"{self.step.value}: {self.detail}" if self.detail else self.step.value

    def cancel(self, reason: str, how: str = "cancelled") -> None:
        if self.ended is None:
            self.ended, self.reason = how, reason

    def refused(self, command: str, reason: str) -> None:
        """A command of the assist's own was refused: it cannot go on."""
        self.cancel(f"{command} {reason}", "failed")

    def _fail(self, reason: str) -> Command:
        self.cancel(reason, "failed")
        return Command()

    def _next(self, step: Step, now: float) -> None:
        self.step, self.step_started, self.detail = step, now, ""
        self._issued = False
        self._progress = None

    # -- scans ----------------------------------------------------------------------------------------

    def wants_port(self) -> bool:
        """Whether the next scans should be searched for the port: while finding, aligning, and
        refining head-on after the fold (no nearer: at the port's mouth the wall is seen edge on)."""
        return self.active and (self.step in (Step.FIND, Step.ALIGN)
                                or (self.step == Step.APPROACH and self.head_on < REFINE_SCANS))

    def on_scan(self, now: float, scan: PlanarScan, finding: PortFinding | None, tunnel: TunnelView | None) -> None:
        """One front scan in odom, with what the finder made of it (None: not searched)."""
        if not self.active:
            return
        pts, _ = scan.points()
        self.points = pts
        if finding is not None and self.wants_port():
            self.last_finding = finding
            if finding.axis is not None and self.fusion.add(now, finding.axis, finding.lateral_sigma):
                self.last_seen = now
                if self.step == Step.APPROACH:
                    self.head_on += 1
        axis = self.fusion.axis
        if tunnel is None or axis is None:
            return
        if tunnel.far is not None:
            self.far = tunnel.far if self.far is None else max(self.far, tunnel.far)
        # The channel measured while the LiDAR is at its mouth or in it, where both sides show
        # along their length; from beyond its far end they are a few returns seen edge on.
        in_reach = self.far is None or float(axis.frame(scan.origin)[0]) < self.far
        if in_reach and tunnel.offset is not None and tunnel.turn is not None \
                and tunnel.side_points >= MIN_TUNNEL_POINTS and abs(tunnel.offset) < GATE_M / 2 \
                and abs(tunnel.turn) < GATE_RAD:
            self.fusion.measure(tunnel)
        if self.step == Step.PASS and self.far is not None:
            al = axis.frame(pts)
            lidar_a = float(axis.frame(scan.origin)[0])
            ahead = (al[:, 0] > self.far + self.cfg.port.band) & (al[:, 0] > lidar_a) \
                & (np.abs(al[:, 1]) < self.cfg.half_width_straight + CORRIDOR_MARGIN_M) \
                & (al[:, 0] < self._pass_target() + self.cfg.front_reach_straight + CORRIDOR_MARGIN_M)
            if ahead.any():
                self.blocked = f"an obstacle on the port axis {float(al[ahead, 0].min() - lidar_a):.2f} m ahead"

    def wants_tunnel(self) -> bool:
        """Whether the next scans should be read for the channel: from the approach on (once the
        axis is refined head-on), so that what odometry drifts at the wall and in the port is seen."""
        return self.active and (self.step in (Step.STRAIGHTEN, Step.PASS)
                                or (self.step == Step.APPROACH and self.head_on >= REFINE_SCANS))

    # -- the tick -----------------------------------------------------------------------------------

    def tick(self, inp: Inputs) -> Command:
        self._t = inp.now
        if not self.active:
            return Command()
        if inp.contacts:
            return self._fail(f"blocked: in contact with {', '.join(inp.contacts)}")
        if self.blocked:
            return self._fail(f"blocked: {self.blocked}")
        limit = STEP_TIMEOUT_S.get(self.step)
        if limit is not None and inp.now - self.step_started > limit:
            if self.step == Step.FIND:
                return self._fail(f"port not found: {self.last_finding.reason or 'the scans disagree'}")
            return self._fail(f"timed out after {limit:.0f} s ({self.detail or 'no progress'})")
        return getattr(self, f"_{self.step.value}")(inp)

    def _find(self, inp: Inputs) -> Command:
        n = len(self.fusion.findings)
        if inp.mode == RECONFIGURING:  # the pilot's legs or arm still on their way: drive after
            self.detail = "waiting for the legs and the arm to stop"
            return Command()
        if n >= FIND_SCANS:
            self._next(Step.ALIGN, inp.now)
            return Command()
        self.detail = f"{n}/{FIND_SCANS} scans agree" if n else "looking for the wall and the port"
        return Command()

    def _lost(self, inp: Inputs) -> str:
        """Why the port counts as lost (a sentence), or ""."""
        if self.fusion.rejected_since is not None and inp.now - self.fusion.rejected_since > LOST_S:
            return "port lost: the newest scans put it elsewhere"
        if inp.now - self.last_seen > LOST_S:
            why = self.last_finding.reason or "the scans disagree"
            return f"port lost: not seen for {inp.now - self.last_seen:.1f} s ({why})"
        return ""

    def _align(self, inp: Inputs) -> Command:
        axis = self.fusion.axis
        lost = self._lost(inp)
        if lost or axis is None:
            return self._fail(lost or "port lost")
        target = -(self.cfg.l1 + self.cfg.sweep_radius[1] + FOLD_MARGIN_M)
        twist, e_a, e_l, e_th = axis_twist(inp.x, axis, target, self.cfg.kp, ALIGN_SPEED)
        self.detail = f"{math.hypot(e_a, e_l):.2f} m, {math.degrees(e_th):.1f} deg to go"
        if abs(e_a) < ARRIVED_M and abs(e_l) < ARRIVED_M and abs(e_th) < ARRIVED_RAD:
            self._next(Step.FOLD, inp.now)
            return Command()
        return Command(twist)

    def _reconfigure(self, inp: Inputs, legs: tuple[float, float], arm: float | None = None,
                     port_transit: bool | None = None) -> tuple[Command, bool]:
        """Ask for ``legs`` (and the arm) once the base is still; True once they have arrived."""
        tol = 2 * self.cfg.tolerance
        if not self._issued:
            if inp.mode != STILL:
                self.detail = "waiting for the base to be still"
                return Command(), False
            blocked = self._sweep_blocked(inp.x, legs)
            if blocked:
                self._fail(f"blocked: {blocked}")
                return Command(), False
            self._issued = True
            self.detail = f"legs to ({math.degrees(legs[0]):.0f}, {math.degrees(legs[1]):.0f}) deg"
            lower = arm if arm is not None and abs(inp.arm_lift - arm) > self.cfg.tolerance else None
            if lower is not None:
                self.detail += ", arm lowered"
            return Command(legs=legs, arm_lift=lower, port_transit=port_transit), False
        legs_there = all(abs(float(inp.x[3 + j]) - legs[j]) <= tol for j in range(2))
        arm_there = arm is None or abs(inp.arm_lift - arm) <= tol
        if not legs_there:
            self.detail = (f"legs to ({math.degrees(legs[0]):.0f}, {math.degrees(legs[1]):.0f}) deg, at "
                           f"({math.degrees(inp.x[3]):.0f}, {math.degrees(inp.x[4]):.0f})")
        elif not arm_there:
            self.detail = f"lowering the arm, at {math.degrees(inp.arm_lift):.0f} deg"
        return Command(), legs_there and arm_there and inp.mode != RECONFIGURING

    def _sweep_blocked(self, x: np.ndarray, legs: tuple[float, float]) -> str:
        """What of the newest scan lies where the legs will sweep (a sentence), or ""."""
        if len(self.points) == 0:
            return ""
        c, s = math.cos(float(x[2])), math.sin(float(x[2]))
        for j in range(2):
            jx = (-1.0 if j == 0 else 1.0) * self.cfg.l1
            joint = np.array([x[0] + c * jx, x[1] + s * jx])
            start = float(x[2] + x[3 + j]) + math.pi / 2  # the leg's direction u(phi) as an odom yaw
            end = float(x[2] + legs[j]) + math.pi / 2
            if abs(wrap_angle(end - start)) < self.cfg.tolerance:
                continue
            hit = in_sweep(self.points, joint, start, end, self.cfg.sweep_radius[j], self.cfg.leg_half_width)
            if hit.any():
                p = self.points[hit][0]
                return f"something at ({p[0]:.2f}, {p[1]:.2f}) m is in leg {j + 1}'s sweep"
        return ""

    def _fold(self, inp: Inputs) -> Command:
        cmd, done = self._reconfigure(inp, self.cfg.legs_l, arm=self.cfg.arm_lowered)
        if done:
            self._next(Step.APPROACH, inp.now)
            # From here the axis is the folded leg's head-on scans' alone: better than the oblique
            # ones, and in odom as it is now (odometry drifts over the drive to the wall).
            self.prior = self.fusion.axis
            self.fusion = AxisFusion()
            self.head_on = 0
            self.last_seen = inp.now
        return cmd

    def _gate(self, e_l: float, e_th: float) -> float:
        worst = abs(e_l) + self.cfg.wheel_reach * abs(e_th)
        return min(max((STOP_M - worst) / (STOP_M - GO_M), 0.0), 1.0)

    def _stalled(self, inp: Inputs, a: float, moving: bool) -> bool:
        if not moving or self._progress is None or a > self._progress[1] + STALL_M:
            self._progress = (inp.now, a)
            return False
        return inp.now - self._progress[0] > STALL_S

    def _approach(self, inp: Inputs) -> Command:
        if self.head_on < REFINE_SCANS:
            reface = self._reface(inp)
            if reface is not None:
                return reface
            self.detail = f"refining the port axis head-on ({self.head_on}/{REFINE_SCANS} scans)"
            lost = self._lost(inp)
            return self._fail(f"{lost} after the fold") if lost else Command()
        axis = self.fusion.axis
        if axis is None:
            return self._fail("port lost")
        target = -(self.cfg.front_reach_l + STANDOFF_M)
        cmd, arrived = self._on_axis(inp, axis, target, APPROACH_SPEED)
        if arrived:
            self._next(Step.STRAIGHTEN, inp.now)
        return cmd

    def _reface(self, inp: Inputs) -> Command | None:
        """Face the port again, where it was before the fold, if the fold moved the base off it.

        Close to the wall the channel is seen only head-on: a few degrees off, its far end hides
        behind its sides and no scan shows a gap. A fold moves the base a little (slip; a loop
        running late on a busy computer compensates the legs' sweep late); this turns and slides
        back onto the axis, without advancing, before the head-on scans are counted."""
        if self.prior is None:
            return None
        target = -(self.cfg.front_reach_l + STANDOFF_M)
        _, e_a, e_l, e_th = axis_twist(inp.x, self.prior, target, self.cfg.kp, ALIGN_SPEED)
        off = abs(e_l) > REFACE_M or abs(e_th) > REFACE_RAD
        settled = abs(e_l) < ARRIVED_M and abs(e_th) < ARRIVED_RAD
        self._refacing = off or (self._refacing and not settled)
        if not self._refacing:
            return None
        self.last_seen = inp.now  # not lost while it turns back to where the port is
        self.detail = f"facing the port again after the fold ({math.degrees(e_th):+.1f} deg, {e_l * 1e3:+.0f} mm off)"
        twist, *_ = axis_twist(inp.x, self.prior, target - e_a, self.cfg.kp, ALIGN_SPEED)  # hold the distance
        return Command(twist)

    def _on_axis(self, inp: Inputs, axis: PortAxis, target: float, speed: float) -> tuple[Command, bool]:
        """Drive forward along the axis until F_b's a reaches ``target``, moving on only while every
        wheel is on the axis; True (and a zero twist) once there."""
        if abs(inp.arm_lift - self.cfg.arm_lowered) > 2 * self.cfg.tolerance:
            self._fail(f"the arm is up ({math.degrees(inp.arm_lift):.1f} deg): the sensor head would strike the port")
            return Command(), False
        _, e_a, e_l, e_th = axis_twist(inp.x, axis, target, self.cfg.kp, speed)
        gate = self._gate(e_l, e_th)
        twist, e_a, e_l, e_th = axis_twist(inp.x, axis, target, self.cfg.kp, speed, gate, forward_only=True)
        self.detail = f"{e_a:.3f} m to go, {e_l * 1e3:+.1f} mm, {math.degrees(e_th):+.2f} deg off the axis"
        if self._stalled(inp, target - e_a, gate > 0 and e_a > STALL_M):
            self._fail(f"blocked: no progress along the port axis for {STALL_S:.0f} s")
            return Command(), False
        if e_a < ARRIVED_M and gate >= 1.0:
            return Command(), True
        return Command(twist), False

    def _straighten(self, inp: Inputs) -> Command:
        cmd, done = self._reconfigure(inp, self.cfg.legs_straight, port_transit=True)
        if done:
            self._next(Step.PASS, inp.now)
        return cmd

    def _pass_target(self) -> float:
        """F_b's a where the rear leg's sweep is clear of the far face (or far on while it is unseen)."""
        if self.far is None:
            return MAX_PASS_M
        return self.far + CLEAR_MARGIN_M + self.cfg.l1 + self.cfg.sweep_radius[0]

    def _pass(self, inp: Inputs) -> Command:
        axis = self.fusion.axis
        if axis is None:
            return self._fail("port lost")
        if self.far is None and float(axis.frame(inp.x[:2])[0]) > MAX_PASS_M - ARRIVED_M:
            return self._fail(f"the port's far end was not seen within {MAX_PASS_M:.0f} m of its entry")
        cmd, arrived = self._on_axis(inp, axis, self._pass_target(), PASS_SPEED)
        if self.far is not None:
            self.detail = f"far face at {self.far:.2f} m; {self.detail}"
        if arrived and self.far is not None:
            self._next(Step.OPEN, inp.now)
        return cmd

    def _open(self, inp: Inputs) -> Command:
        cmd, done = self._reconfigure(inp, self.cfg.legs_u)
        if done:
            self._next(Step.DONE, inp.now)
            self.ended = "done"
            return Command(port_transit=False)
        return cmd
