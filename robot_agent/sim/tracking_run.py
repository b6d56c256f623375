"""A tracking run on the simulated body alone: the paper's feedback law at the control rate on a
minimum-snap trajectory at fixed legs, the wheels following their goals first order (the simulated
XM430), the body stepped directly, the true pose fed back (the paper's VICON). No agent, no Zenoh:
what the traction benches and tests drive (bench/bench_square_paths.py, bench/bench_roll_table.py,
tests/test_sim_traction.py); bench/bench_tracking.py runs the agent's own loop instead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_agent.control.feedback import FeedbackController
from robot_agent.control.trajectory import TrajectoryConfig, plan_trajectory
from robot_agent.description import RobotDescription
from robot_agent.model.trajectory_metrics import absolute_trajectory_error
from robot_agent.servos.dynamixel.servo_model import TIME_CONSTANT_S, relax
from robot_agent.sim.body import SimulatedBody, TractionOptions

SETTLE_S = 1.0  # the run goes on this long after the trajectory's end
Waypoint = tuple[float, float, float]  # (x, y, theta) in F_I


@dataclass(frozen=True)
class TrackingRun:
    """One run, sampled every control tick (after the body's step)."""

    poses: np.ndarray  # (n, 5) true x
    reference: np.ndarray  # (n, 5) x_d at the same instants
    roll: np.ndarray  # (n,) rad (0 without traction)
    slips: np.ndarray  # (n, 4) m/s (0 without traction)
    rolled_over: bool

    @property
    def ate(self) -> float:
        return absolute_trajectory_error(self.poses, self.reference)

    @property
    def max_error(self) -> float:
        return float(np.hypot(*(self.poses[:, :2] - self.reference[:, :2]).T).max())

    @property
    def end_error(self) -> float:
        return float(np.hypot(*(self.poses[-1, :2] - self.reference[-1, :2])))

    @property
    def end_heading(self) -> float:
        return math.remainder(float(self.poses[-1, 2] - self.reference[-1, 2]), math.tau)

    @property
    def max_slip(self) -> float:
        return float(np.abs(self.slips).max())


def track_waypoints(desc: RobotDescription, legs_deg: tuple[float, float], waypoints: Sequence[Waypoint], *,
                    traction: TractionOptions | None = None, closed: bool = True, lift_rad: float = 0.0,
                    settle_s: float = SETTLE_S) -> TrackingRun:
    """Track (x, y, theta) waypoints at fixed legs (deg); open loop (``closed=False``) is K_p = 0
    on the base, the feed-forward alone."""
    phi = np.radians(np.asarray(legs_deg, dtype=float))
    waypoints_5d = [[x, y, th, phi[0], phi[1]] for x, y, th in waypoints]
    traj = plan_trajectory(waypoints_5d, TrajectoryConfig.from_description(desc))
    ctrl = FeedbackController.from_description(desc)
    if not closed:
        ctrl = FeedbackController(ctrl.model, (0.0, 0.0, 0.0, *ctrl.kp[3:]), ctrl.u_lim)
    body = SimulatedBody(desc, np.array(waypoints_5d[0]), traction=traction, arm_lift=lambda: lift_rad)
    dt = 1.0 / desc.control.rate_hz
    rates = np.zeros(4)
    poses, refs, rolls, slips = [], [], [], []
    for k in range(round((traj.duration + settle_s) / dt)):
        x_d, xdot_d = traj.sample(k * dt)
        goals = ctrl.tick(body.x, x_d, xdot_d).u[:4]
        rates = np.array([relax(v, g, TIME_CONSTANT_S, dt)[0] for v, g in zip(rates, goals, strict=True)])
        body.step(dt, rates, phi, np.zeros(2))
        poses.append(body.pose())
        refs.append(traj.sample((k + 1) * dt)[0])
        rolls.append(body.roll)
        slips.append(body.wheel_slips if body.wheel_slips is not None else np.zeros(4))
    return TrackingRun(np.array(poses), np.array(refs), np.array(rolls), np.array(slips), body.rolled_over)
