"""The paper's controller demo as a benchmark: trajectory tracking error with fixed and dynamic legs.

    .venv/bin/python bench/bench_tracking.py [--seed N] [--slip F] [--noise F]

The paper (Control System; Experimental Set Up; Experimental Evaluation: Controllability) tracks a
pre-defined 5D trajectory with (a) fixed legs, omni-directional motions, and (b) dynamic legs,
through a narrow path, with VICON feedback at 100 Hz: "the error magnitude for the xy-position and
orientation was less than 0.018 m and 0.6 deg at any time instant for both motions".

What runs is the system, not a model of it: the agent's own 100 Hz loop
(robot_agent.agent.loop.Agent) on a SimClock stepped tick by tick, driving the simulated robot of
``mirrax agent --sim``: the in-process servo bus (robot_agent.servos.sim: the XM430 model, wheels
first order with its time constant, legs rate-limited) and the simulated body
(robot_agent.sim.body, SlipModel for slip and noise), in the default cell's outer area, its solids
checked (a collision stops the base and is reported). The LiDARs and the detector are left off:
with the ground truth as the pose they only cost time. The trajectory is planned by
robot_agent.control.trajectory (minimum snap, the paper's feasibility scaling) and handed to the
loop as its go-to-goal tracker (a GoalTracker over the whole multi-waypoint trajectory), so every
tick is the agent's chain: reference -> supervisor.command_twist -> supervisor.tick ->
FeedbackController.tick (x_c' = x_d' + K_p (x_d - x), then x_f' = beta x_c') -> wheel goals and
the leg setpoint -> servos; next tick the servos' measured rates move the body. (With no tracker,
e.g. while the static-only variant reconfigures, the loop runs robot_agent/control/step.py's
control_step instead: the same controller on the supervisor's twist and leg targets.)

Feedback: ``ground_truth`` (the pose source standing in for VICON); with slip, also ``odometry``
(the wheels' own estimate: it cannot see slip) and open loop (K_p zero on p_x, p_y, theta: the
feed-forward alone) to show what the feedback corrects.

Dynamic legs. The robot's supervisor enforces static-only reconfiguration (SPEC 3: legs move only
while the base stands still), and the paper's demo moved the legs while driving. So (b) runs twice:
- ``dynamic`` (the paper's): the same loop with the static-only rule lifted for this run only, by a
  Supervisor whose leg targets follow the trajectory's (:class:`LegsFollowTrajectory`); every other
  check of the supervisor stays. This is the figure to compare with the paper.
- ``static-only`` (what the robot executes): fold in place through cmd_legs, drive the path with
  the legs fixed, stop, unfold through cmd_legs, all through the agent as the operator would. Its
  leg error is counted while driving only (a reconfiguration is a step to a target, with no
  reference between); its xy and heading errors count throughout (the base should not move while
  the legs do).

Trajectories: (a) rests at every waypoint (each piece planned on its own: straight segments, so
the path is the polygon of its waypoints); (b) passes through its waypoints in one motion, as the
paper's mav_trajectory_generation does. Minimum snap through (a)'s corners without stopping
bulges half a metre out of the polygon at this speed, into the cell's walls.

Figures per run (robot_agent.model.trajectory_metrics): the planned duration, max and RMS xy error
and max heading and leg errors over every tick from the start until the go-to-goal ends (arrived
within ARRIVED_M and ARRIVED_RAD after the trajectory's end, or SETTLE_S after it), ATE
(SE(2)-aligned RMSE), the error at that end, the share of ticks at an actuator limit (beta < 1),
and whether the paper's 0.018 m / 0.6 deg hold.

Traction: one more run per demo (and of the static-only variant) with the body's opt-in traction
and roll model (robot_agent/sim/body.py, ``mirrax agent --sim --traction``: the description's
``[traction]`` coefficients, every one an assumption). A row whose true base moved faster in one
tick than any twist the robot accepts (command_margin x max_speed) is marked "not physical": the
simulation, not the controller, failed there.

The servo time constant is the simulated XM430's (robot_agent/servos/dynamixel/servo_model.py), a
model choice, and the errors are its lag: two more rows for (a) show the figures with faster
servos. Not for (b): SimulatedBody moves the base with the leg rates the servos report at the end
of each tick, and a position servo that settles within a tick (tau of 20 ms and less here) reports
a rate well below the tick's mean, so the forward map drags the base (in (b), 9.0 mm instead of
3.8 at 20 ms, 15.8 instead of 2.0 at 10 ms, checked by feeding the mean rate instead). At the
model's 50 ms the two agree to 0.1 mm.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.robot import Robot
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.control.feedback import FeedbackController, ScaledCommand
from robot_agent.control.goal import SETTLE_S, GoalTracker
from robot_agent.control.supervisor import Mode, Supervisor, SupervisorConfig, SupervisorOutput
from robot_agent.control.trajectory import ScalingHistory, Trajectory, TrajectoryConfig, plan_trajectory
from robot_agent.description import RobotDescription, load_description
from robot_agent.model.geometry import footprint_width
from robot_agent.model.trajectory_metrics import TrackingFigures, tracking_figures
from robot_agent.servos.dynamixel.servo_model import TIME_CONSTANT_S
from robot_agent.servos.sim import SimServoBus
from robot_agent.sim.body import SlipModel, TractionOptions
from robot_agent.sim.world import StartPose, World, load_world
from robot_agent.wire import messages as m

# The paper's reported bound on the error at any instant (Experimental Evaluation: Controllability).
PAPER_MAX_XY_M = 0.018
PAPER_MAX_HEADING_DEG = 0.6
# Slip and wheel-rate noise of the slip runs: what bench/bench_survey.py flies the survey with.
SLIP = 0.05
NOISE = 0.02
START_S = 0.1  # ticks at rest before the trajectory starts (torque on, goals at rest)
PHASE_TIMEOUT_S = 30.0  # a reconfiguration or a settle that takes longer has failed
# The servo model's time constant is a model choice, not a datasheet figure: how the figures move
# with faster servos (ground truth, no slip; fixed legs only, see the module docstring).
SERVO_TIME_CONSTANTS_S = (0.02, 0.01)

DEG = math.pi / 180.0
FEEDBACKS = ("ground_truth", "odometry", "open_loop")


@dataclass(frozen=True)
class Demo:
    """A demo trajectory: the start in F_I and waypoints as offsets from it.

    ``waypoints`` rows are (dx m, dy m, dtheta deg, phi_1 deg, phi_2 deg): position (along F_I's
    axes) and heading relative to the start, legs absolute.
    """

    name: str
    start_xy_theta_deg: tuple[float, float, float]
    waypoints: tuple[tuple[float, float, float, float, float], ...]
    stop_at_waypoints: bool  # rest at every waypoint (straight segments), or pass through them

    def plan(self, config: TrajectoryConfig) -> Trajectory:
        """The feasible trajectory (module docstring: Trajectories)."""
        poses = self.poses()
        return plan_stop_and_go(poses, config) if self.stop_at_waypoints else plan_trajectory(poses, config)

    def poses(self) -> np.ndarray:
        """Waypoints as x = [p_x, p_y, theta, phi_1, phi_2] (m, rad) in F_I."""
        x0, y0, th0 = self.start_xy_theta_deg
        return np.array([[x0 + dx, y0 + dy, (th0 + dth) * DEG, p1 * DEG, p2 * DEG]
                         for dx, dy, dth, p1, p2 in self.waypoints])

    @property
    def legs_vary(self) -> bool:
        return len({w[3:] for w in self.waypoints}) > 1


# (a) omni-directional motions at the U, each from rest to rest: forward, sideways, back while
# turning 90 deg, diagonal, and a turn in place; 3.7 m of path, ending away from the start (so
# slip leaves an end error). In the default cell's outer area, clear of its walls at any heading.
FIXED = Demo("(a) fixed legs (0, 0)", (-1.75, 0.0, 0.0), (
    (0.0, 0.0, 0.0, 0.0, 0.0),
    (1.0, 0.0, 0.0, 0.0, 0.0),
    (1.0, 1.0, 0.0, 0.0, 0.0),
    (0.0, 1.0, 90.0, 0.0, 0.0),
    (0.5, 0.5, 90.0, 0.0, 0.0),
    (0.5, 0.5, 0.0, 0.0, 0.0),
), stop_at_waypoints=True)
# (b) a narrow path, in one continuous motion through the waypoints: 2 m forward while the legs
# fold from the U through (45, -45) to the trapezoid (70, -70), the narrowest, and open again.
# Evenly spaced, so the minimum-snap path neither turns back nor overshoots the legs much.
DYNAMIC = Demo("(b) dynamic legs U -> (45, -45) -> (70, -70) -> (45, -45) -> U", (-2.75, 0.0, 0.0), (
    (0.0, 0.0, 0.0, 0.0, 0.0),
    (0.5, 0.0, 0.0, 45.0, -45.0),
    (1.0, 0.0, 0.0, 70.0, -70.0),
    (1.5, 0.0, 0.0, 45.0, -45.0),
    (2.0, 0.0, 0.0, 0.0, 0.0),
), stop_at_waypoints=False)


def plan_stop_and_go(poses: np.ndarray, config: TrajectoryConfig) -> Trajectory:
    """One trajectory that rests at every waypoint: each pair planned on its own (a straight
    segment in x, feasible by the paper's scaling), the pieces laid end to end. Each piece starts
    and ends at rest (derivatives 1..r-1 zero), so they join continuously up to jerk for minimum
    snap (the planner's through-waypoint output is smoother, C^(2r-2)); the scaling history lists
    every piece's scalings in order."""
    pieces = []
    start = poses[0]
    for end in poses[1:]:
        piece = plan_trajectory(np.vstack([start, end]), config)
        pieces.append(piece)
        start = piece.waypoints[-1]  # theta as unwrapped so far
    knots = np.concatenate([[0.0], np.cumsum([p.duration for p in pieces])])
    waypoints = np.vstack([pieces[0].waypoints[0], *(p.waypoints[-1] for p in pieces)])
    scaling = ScalingHistory(tuple(f for p in pieces for f in p.scaling.factors),
                             tuple(r for p in pieces for r in p.scaling.peak_ratios))
    return Trajectory(knots, np.concatenate([p.coefficients for p in pieces]), waypoints,
                      pieces[0].derivative_order, scaling)


# --------------------------------------------------------------------------- the loop's parts


class LegsFollowTrajectory(Supervisor):
    """The agent's supervisor with the static-only rule lifted, for the paper's dynamic-leg run:
    the leg targets it hands the controller each tick are the trajectory's (while a reference is
    set), so the legs move while the base drives. Every other check is the supervisor's own."""

    def __init__(self, config: SupervisorConfig) -> None:
        super().__init__(config)
        self.reference: Callable[[float], tuple[float, float]] | None = None

    def tick(self, now: float, wheel_rates: Sequence[float], legs: Sequence[float],
             arm: Sequence[float] | None = None) -> SupervisorOutput:
        out = super().tick(now, wheel_rates, legs, arm)  # type: ignore[arg-type]
        if out.stop or self.reference is None:
            return out
        return replace(out, leg_targets=self.reference(now))


class ObservedController:
    """The agent's FeedbackController, each command's beta noted (beta < 1: at an actuator limit)."""

    def __init__(self, inner: FeedbackController) -> None:
        self.inner = inner
        self.betas: list[float] = []

    def tick(self, x: Sequence[float], x_d: Sequence[float], xdot_d: Sequence[float]) -> ScaledCommand:
        cmd = self.inner.tick(x, x_d, xdot_d)
        self.betas.append(cmd.beta)
        return cmd

    def stopped(self) -> ScaledCommand:
        return self.inner.stopped()


def open_loop(controller: FeedbackController) -> FeedbackController:
    """The same controller with K_p zero on p_x, p_y and theta: the trajectory's feed-forward alone
    (the legs keep their gain: they are position servos either way)."""
    return replace(controller, kp=(0.0, 0.0, 0.0, *controller.kp[3:]))


@dataclass
class Harness:
    """One simulated robot and its agent, stepped in lockstep on a SimClock."""

    desc: RobotDescription
    sim: SimulatedMirrax
    agent: Agent
    clock: SimClock
    controller: ObservedController
    contacts: set[str]

    @classmethod
    def build(cls, desc: RobotDescription, world: World, start: np.ndarray, *, feedback: str,
              slip: SlipModel | None, seed: int, dynamic: bool = False,
              servo_time_constant_s: float = TIME_CONSTANT_S, traction: bool = False) -> Harness:
        if feedback not in FEEDBACKS:
            raise ValueError(f"feedback must be one of {FEEDBACKS}, got {feedback!r}")
        here = copy.copy(world)  # the same solids; this run's own start
        here.start = StartPose(float(start[0]), float(start[1]), float(start[2]), (float(start[3]), float(start[4])))
        clock = SimClock()
        # The agent's simulated servos: SimulatedMirrax's own bus, its time constant made explicit.
        bus = SimServoBus(desc, clock=clock.now, initial={"leg_1": here.start.legs[0], "leg_2": here.start.legs[1]},
                          time_constant_s=servo_time_constant_s)
        # traction: the body's opt-in traction and roll model, with the description's (assumed) coefficients
        options = TractionOptions.from_description(desc) if traction else None
        sim = SimulatedMirrax(desc, here, clock.now, slip=slip, seed=seed, bus=bus, traction=options)
        robot = Robot(sim.bus, arm_lift=sim.arm_lift, ground_truth=sim.body, physics=sim)
        source = "odometry" if feedback == "odometry" else "ground_truth"
        agent = Agent(desc, robot, clock, pose_source=source)
        if dynamic:
            agent.supervisor = LegsFollowTrajectory(agent.supervisor.config)
        inner = open_loop(agent.controller) if feedback == "open_loop" else agent.controller
        controller = ObservedController(inner)
        agent.controller = controller  # type: ignore[assignment]
        return cls(desc, sim, agent, clock, controller, set())

    def step(self) -> float:
        """One tick at the clock's time; returns that time (the body is then where it is at it)."""
        now = self.clock.now()
        self.agent.tick(now)
        self.contacts.update(self.sim.body.last_collision)
        self.clock.advance_to(now + self.agent.period)
        return now

    def truth(self) -> np.ndarray:
        return self.sim.body.pose()

    def saturated(self) -> float:
        betas = np.asarray(self.controller.betas)
        return float(np.mean(betas < 1.0)) if len(betas) else 0.0


@dataclass
class RunResult:
    label: str
    duration_s: float  # the trajectory's, or (static-only) from the fold's command to the unfold's end
    times: np.ndarray
    actual: np.ndarray  # (n, 5) true poses
    reference: np.ndarray  # (n, 5)
    figures: TrackingFigures
    saturated: float  # share of controller ticks with beta < 1
    contacts: tuple[str, ...]

    @property
    def meets_paper(self) -> bool:
        return self.figures.within(PAPER_MAX_XY_M, PAPER_MAX_HEADING_DEG * DEG)

    @property
    def peak_speed_m_s(self) -> float:
        """The true base's fastest speed over one tick (a sanity check on the simulation)."""
        if len(self.times) < 2:
            return 0.0
        return float(np.max(np.hypot(*np.diff(self.actual[:, :2], axis=0).T) / np.diff(self.times)))


def _label(feedback: str, slip: SlipModel | None, traction: bool = False) -> str:
    what = {"ground_truth": "ground truth", "odometry": "odometry", "open_loop": "open loop"}[feedback]
    if slip is None or not (slip.slip or slip.noise):
        what += ", no slip"
    else:
        what += f", slip {slip.slip:g} noise {slip.noise:g}"
    return what + (", traction" if traction else "")


def _reference_at(traj: Trajectory, t: float) -> np.ndarray:
    return traj.sample(min(max(t, 0.0), traj.duration))[0]


def run_trajectory(desc: RobotDescription, world: World, demo: Demo, *, feedback: str = "ground_truth",
                   slip: SlipModel | None = None, seed: int = 0,
                   servo_time_constant_s: float = TIME_CONSTANT_S, traction: bool = False) -> RunResult:
    """The demo's trajectory tracked by the agent's loop; legs follow it if the demo's legs vary."""
    poses = demo.poses()
    h = Harness.build(desc, world, poses[0], feedback=feedback, slip=slip, seed=seed, dynamic=demo.legs_vary,
                      servo_time_constant_s=servo_time_constant_s, traction=traction)
    traj = demo.plan(h.agent.trajectory_config)
    for _ in range(round(START_S / h.agent.period)):
        h.step()
    t0 = h.clock.now()
    if isinstance(h.agent.supervisor, LegsFollowTrajectory):
        h.agent.supervisor.reference = lambda now: tuple(_reference_at(traj, now - t0)[3:])  # type: ignore[assignment]
    h.agent.tracker = GoalTracker(traj, t0, traj.waypoints[-1].copy())
    times, actual, reference = [], [], []
    deadline = t0 + traj.duration + SETTLE_S + PHASE_TIMEOUT_S
    while h.agent.tracker is not None:  # until the go-to-goal ends: arrived, or SETTLE_S after the end
        if h.clock.now() > deadline:
            raise RuntimeError(f"{demo.name}: the go-to-goal did not end by {deadline - t0:.0f} s")
        now = h.step()
        times.append(now - t0)
        actual.append(h.truth())
        reference.append(_reference_at(traj, now - t0))
    act, ref = np.array(actual), np.array(reference)
    label = _label(feedback, slip, traction)
    if servo_time_constant_s != TIME_CONSTANT_S:
        label += f", servo tau {1e3 * servo_time_constant_s:g} ms"
    return RunResult(label, traj.duration, np.array(times), act, ref,
                     tracking_figures(act, ref), h.saturated(), tuple(sorted(h.contacts)))


def _until(h: Harness, done: Callable[[], bool], what: str, record: Callable[[float], None]) -> None:
    deadline = h.clock.now() + PHASE_TIMEOUT_S
    while not done():
        if h.clock.now() > deadline:
            raise RuntimeError(f"static-only run: {what} took longer than {PHASE_TIMEOUT_S:.0f} s "
                               f"(supervisor {h.agent.supervisor.mode.value}, last outcome {h.agent.outcome.text!r})")
        record(h.step())


def _reconfigure(h: Harness, legs: np.ndarray, record: Callable[[float], None]) -> None:
    """cmd_legs through the agent, as the operator sends it, and the ticks until the legs arrive."""
    h.agent.submit("cmd_legs", m.joint_state(["leg_1", "leg_2"], [float(legs[0]), float(legs[1])]))
    record(h.step())  # the command is applied in this tick
    if h.agent.outcome.command != "cmd_legs" or h.agent.outcome.refused:
        raise RuntimeError(f"static-only run: cmd_legs {h.agent.outcome.text}")
    _until(h, lambda: h.agent.supervisor.mode != Mode.RECONFIGURING, "the reconfiguration", record)


@dataclass
class _StaticReference:
    """The static-only run's reference as it goes on: the pose the base is held at while the legs
    move (no leg reference then: the actual legs stand in), or the drive's trajectory."""

    hold: np.ndarray
    drive: Trajectory | None = None
    t_drive: float = 0.0

    def at(self, now: float, x: np.ndarray) -> np.ndarray:
        if self.drive is not None:
            return _reference_at(self.drive, now - self.t_drive)
        ref = self.hold.copy()
        ref[3:] = x[3:]
        return ref


def run_static_only(desc: RobotDescription, world: World, demo: Demo, *, feedback: str = "ground_truth",
                    slip: SlipModel | None = None, seed: int = 0, traction: bool = False) -> RunResult:
    """What the robot executes for a dynamic-leg demo under its static-only rule: fold in place to
    the narrowest configuration of the demo, drive its path with the legs fixed, stop, unfold."""
    poses = demo.poses()
    narrow = min(poses[:, 3:], key=lambda legs: footprint_width(desc, float(legs[0]), float(legs[1])))
    h = Harness.build(desc, world, poses[0], feedback=feedback, slip=slip, seed=seed, traction=traction)
    ref = _StaticReference(poses[0].copy())
    times: list[float] = []
    actual: list[np.ndarray] = []
    reference: list[np.ndarray] = []

    def record(now: float) -> None:
        x = h.truth()
        times.append(now)
        actual.append(x)
        reference.append(ref.at(now, x))

    dwell = desc.control.stationary_dwell_s + START_S  # the supervisor's stillness before a leg command
    for _ in range(round(dwell / h.agent.period)):
        h.step()
    t_start = h.clock.now()
    _reconfigure(h, narrow, record)
    drive = poses.copy()
    drive[:, 3:] = narrow  # the legs fixed where cmd_legs put them (the supervisor holds them there)
    drive[0, :3] = h.agent.x[:3]  # from where the robot believes it stands, as its go-to-goal plans
    traj = plan_trajectory(drive, h.agent.trajectory_config)
    h.agent.tracker = GoalTracker(traj, h.clock.now(), traj.waypoints[-1].copy())
    ref.drive, ref.t_drive = traj, h.clock.now()
    _until(h, lambda: h.agent.tracker is None, "the drive", record)
    _until(h, lambda: h.agent.supervisor.mode == Mode.IDLE, "standing still after the drive", record)
    ref.hold, ref.drive = traj.waypoints[-1].copy(), None
    _reconfigure(h, poses[-1, 3:], record)
    act, refs = np.array(actual), np.array(reference)
    return RunResult(f"static-only, {_label(feedback, slip, traction)}", h.clock.now() - t_start,
                     np.array(times) - t_start, act, refs, tracking_figures(act, refs), h.saturated(),
                     tuple(sorted(h.contacts)))


# --------------------------------------------------------------------------- the table


def _row(r: RunResult, fastest: float) -> str:
    f = r.figures
    met = "yes" if r.meets_paper else "no"
    hit = f" (contact: {', '.join(r.contacts)})" if r.contacts else ""
    if r.peak_speed_m_s > fastest:  # faster than any twist the robot accepts: the simulation failed there
        hit += f" (base at {r.peak_speed_m_s:.1f} m/s in one tick, above the {fastest:.2f} m/s the robot " \
               "accepts as a command: not physical)"
    return (f"| {r.label} | {r.duration_s:.1f} | {1e3 * f.max_xy_m:.1f} | {1e3 * f.rms_xy_m:.1f} | "
            f"{math.degrees(f.max_heading_rad):.2f} | {math.degrees(f.max_leg_rad):.2f} | {1e3 * f.ate_m:.1f} | "
            f"{1e3 * f.end_xy_m:.1f} / {math.degrees(f.end_heading_rad):.2f} | {100 * r.saturated:.0f}% | {met}{hit} |")


HEADER = ("| run | duration s | max xy mm | RMS xy mm | max heading deg | max leg deg | ATE mm | "
          "end mm / deg | at a limit | paper's 18 mm / 0.6 deg |\n|---|---|---|---|---|---|---|---|---|---|")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0, help="the slip noise's seed")
    p.add_argument("--slip", type=float, default=SLIP, help="wheel slip fraction of the slip runs")
    p.add_argument("--noise", type=float, default=NOISE, help="wheel rate noise (fraction) of the slip runs")
    args = p.parse_args(argv)
    desc = load_description()
    world = load_world(None, desc)
    slip = SlipModel(args.slip, args.noise)
    cases = [(None, "ground_truth"), (slip, "ground_truth"), (slip, "odometry"), (slip, "open_loop")]
    kp = desc.control.kp
    print(f"Agent loop at {desc.control.rate_hz:.0f} Hz, K_p = {kp}, ground-truth pose as the paper's VICON; "
          f"trajectory speed {desc.control.trajectory_speed} m/s, feasibility margin {desc.control.trajectory_margin}")
    for demo in (FIXED, DYNAMIC):
        traj = demo.plan(TrajectoryConfig.from_description(desc))
        widths = sorted({round(footprint_width(desc, *map(float, w[3:])), 4) for w in demo.poses()})
        print(f"\n{demo.name}: {len(demo.waypoints) - 1} segments, planned {traj.duration:.1f} s "
              f"(feasibility scalings {[round(s, 3) for s in traj.scaling.factors]}), "
              f"footprint widths {widths} m")
        print(HEADER)
        top = desc.limits.command_margin * desc.limits.max_speed  # twists beyond this are refused
        for s, fb in cases:
            print(_row(run_trajectory(desc, world, demo, feedback=fb, slip=s, seed=args.seed), top), flush=True)
        print(_row(run_trajectory(desc, world, demo, traction=True), top), flush=True)
        if demo.legs_vary:
            for s, fb in cases[:2]:
                print(_row(run_static_only(desc, world, demo, feedback=fb, slip=s, seed=args.seed), top), flush=True)
            print(_row(run_static_only(desc, world, demo, traction=True), top), flush=True)
        else:  # moving legs with a faster servo meet a simulator limit (module docstring)
            for tau in SERVO_TIME_CONSTANTS_S:
                print(_row(run_trajectory(desc, world, demo, servo_time_constant_s=tau), top), flush=True)


if __name__ == "__main__":
    main()
