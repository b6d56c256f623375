"""Wheel odometry: the pose integrated from measured wheel rates and leg angles (no ground truth).

The same forward map the paper gives (x' = A^+ u_v), in its least-squares form because measured
rates carry noise and slip and so lie slightly off the range of A; the residual is kept as a
health figure (a large one means wheels are slipping against each other).
"""

from __future__ import annotations

import math

import numpy as np

from robot_agent.model.kinematics import KinematicParams, actuation_matrix, forward_map_least_squares


class WheelOdometry:
    def __init__(self, kp: KinematicParams, start: np.ndarray) -> None:
        self.kp = kp
        self.x = np.array(start, dtype=float)
        self.velocity = np.zeros(5)  # x' in F_I
        self.residual = 0.0
        self._legs_read = False  # the start's leg angles are a guess until the first reading

    def update(self, dt: float, wheel_rates: np.ndarray, leg_angles: np.ndarray, leg_rates: np.ndarray) -> np.ndarray:
        legs = np.asarray(leg_angles, float)
        # The legs' motion since the last update from their encoders, not the rate read at its end:
        # that moved the wheels about the joints over the step (as in robot_agent.sim.body).
        moved = dt > 0 and self._legs_read
        leg_step = (legs - self.x[3:]) / dt if moved else np.asarray(leg_rates, float)
        self._legs_read = True
        u = np.concatenate([np.asarray(wheel_rates, float), leg_step])
        mid = self.x.copy()
        mid[3:] = (self.x[3:] + legs) / 2
        xdot, self.residual = forward_map_least_squares(actuation_matrix(self.kp, mid), u)
        self.x[:3] += xdot[:3] * dt
        self.x[2] = math.remainder(self.x[2], math.tau)
        self.x[3:] = leg_angles
        self.velocity = xdot
        return self.x

    def body_twist(self) -> tuple[float, float, float]:
        """(v_x, v_y, omega) in the body frame."""
        c, s = math.cos(self.x[2]), math.sin(self.x[2])
        vx, vy = self.velocity[0], self.velocity[1]
        return (c * vx + s * vy, -s * vx + c * vy, float(self.velocity[2]))
