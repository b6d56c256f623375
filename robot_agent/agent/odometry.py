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

    def update(self, dt: float, wheel_rates: np.ndarray, leg_angles: np.ndarray, leg_rates: np.ndarray) -> np.ndarray:
        u = np.concatenate([np.asarray(wheel_rates, float), np.asarray(leg_rates, float)])
        mid = self.x.copy()
        mid[3:] = (self.x[3:] + np.asarray(leg_angles)) / 2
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
