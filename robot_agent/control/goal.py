"""Go-to-goal: a trajectory from the current pose to a floor point with the legs fixed, tracked
with the feedback law (paper: Control System). Pure: time is passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_agent.control.trajectory import Trajectory, TrajectoryConfig, plan_trajectory
from robot_agent.model.frames import wrap_angle

# After the trajectory ends, hold the goal until within these (m, rad) or this long (s).
ARRIVED_M = 0.01
ARRIVED_RAD = math.radians(1.0)
SETTLE_S = 2.0


@dataclass(slots=True)
class GoalTracker:
    trajectory: Trajectory
    t0: float
    goal: np.ndarray  # x at the end (5,)

    @classmethod
    def plan(
        cls, config: TrajectoryConfig, now: float, x: np.ndarray, goal_xy_theta: tuple[float, float, float]
    ) -> GoalTracker:
        """Plan from x to the goal pose, legs where they are. Raises TrajectoryError if it cannot."""
        start = np.array(x, dtype=float)
        end = start.copy()
        end[0], end[1] = goal_xy_theta[0], goal_xy_theta[1]
        # the short way round: theta is unwrapped about the start
        end[2] = start[2] + wrap_angle(goal_xy_theta[2] - start[2])
        traj = plan_trajectory(np.vstack([start, end]), config)
        return cls(traj, now, end)

    def reference(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        t = now - self.t0
        if t >= self.trajectory.duration:
            return self.goal.copy(), np.zeros(5)
        return self.trajectory.sample(t)

    def done(self, now: float, x: np.ndarray) -> bool:
        t = now - self.t0
        if t < self.trajectory.duration:
            return False
        near = math.hypot(*(x[:2] - self.goal[:2])) < ARRIVED_M and abs(wrap_angle(x[2] - self.goal[2])) < ARRIVED_RAD
        return near or t > self.trajectory.duration + SETTLE_S
