"""The simulated MIRRAX body: ground-truth motion on the floor from the servos' measured rates.

The servo layer (simulated or emulated) turns goals into measured wheel rates and leg angles;
this module moves the robot with them through the forward map, the way the real robot's wheels
move it. Slip and noise act on the truth only, so wheel odometry, which sees the clean measured
rates, drifts from it as on hardware. The robot may not pass through the world's solids (checked
in 3D by the caller's collision check, robot_agent.sim.clearance): a step that would end in a
collision is not taken, and the solids hit are reported.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.kinematics import KinematicParams, actuation_matrix, forward_map_least_squares

# Given a pose x = [p_x, p_y, theta, phi_1, phi_2] in F_I, the names of the solids the robot touches there.
CollisionCheck = Callable[[np.ndarray], list[str]]


@dataclass(slots=True)
class SlipModel:
    """Per-wheel effective rate = rate * (1 - slip) + N(0, noise * |rate|), drawn every step."""

    slip: float = 0.0
    noise: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.slip < 1.0:
            raise ValueError(f"slip must be in [0, 1), got {self.slip}")
        if self.noise < 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")


@dataclass(slots=True)
class StepResult:
    collided_with: list[str] = field(default_factory=list)

    @property
    def collided(self) -> bool:
        return bool(self.collided_with)


class SimulatedBody:
    """Ground truth x, advanced by :meth:`step` from measured wheel rates and leg angles."""

    def __init__(
        self,
        desc: RobotDescription,
        start: np.ndarray,
        collides: CollisionCheck | None = None,
        slip: SlipModel | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.desc = desc
        self.kp = KinematicParams.from_description(desc)
        self.x = np.array(start, dtype=float)
        if self.x.shape != (5,):
            raise ValueError(f"start pose must be [p_x, p_y, theta, phi_1, phi_2], got shape {self.x.shape}")
        self.collides = collides
        self.slip = slip or SlipModel()
        self.rng = rng or np.random.default_rng(0)
        self.last_collision: list[str] = []

    def pose(self) -> np.ndarray:
        """The ground truth x = [p_x, p_y, theta, phi_1, phi_2] in F_I (a copy)."""
        return self.x.copy()

    def step(self, dt: float, wheel_rates: np.ndarray, leg_angles: np.ndarray, leg_rates: np.ndarray) -> StepResult:
        """Move by dt seconds. Legs follow their measured angles; the base follows the wheels."""
        w = np.asarray(wheel_rates, dtype=float)
        if self.slip.slip or self.slip.noise:
            w = w * (1.0 - self.slip.slip) + self.rng.normal(0.0, 1.0, 4) * self.slip.noise * np.abs(w)
        u = np.concatenate([w, np.asarray(leg_rates, dtype=float)])
        # Mid-point configuration: the Jacobian changes with theta and the legs during the step.
        mid = self.x.copy()
        mid[3:] = (self.x[3:] + np.asarray(leg_angles)) / 2
        xdot, _ = forward_map_least_squares(actuation_matrix(self.kp, mid), u)
        mid[2] = self.x[2] + xdot[2] * dt / 2
        xdot, _ = forward_map_least_squares(actuation_matrix(self.kp, mid), u)
        new = self.x.copy()
        new[:3] += xdot[:3] * dt
        new[2] = math.remainder(new[2], math.tau)
        new[3:] = leg_angles
        hit = self.collides(new) if self.collides else []
        if hit:
            # The body stops against the obstacle; the legs are where the servos say they are
            # (a leg swung into a wall is reported the same way and the base does not move).
            new[:3] = self.x[:3]
        self.x = new
        self.last_collision = hit
        return StepResult(hit)
