"""A fast path for u_v = A(x) x' (paper eq. idk), for the 100 Hz loop and the trajectory checks.

:func:`robot_agent.model.kinematics.actuation_matrix` is the reference; it allocates numpy arrays
and loops per call (tens of microseconds). The control tick only needs the product A(x) x', so
:class:`ActuationModel` precomputes the per-wheel constants once and evaluates the same formulas
with math scalars (:meth:`ActuationModel.rates`), or vectorised over many samples
(:meth:`ActuationModel.rates_batch`). Tests hold both to ``actuation_matrix`` to 1e-12.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.kinematics import LEG_OF_WHEEL, N_INPUT, N_STATE, N_WHEELS, Frame, KinematicParams


@dataclass(frozen=True, slots=True)
class ActuationModel:
    """Per-wheel constants of A = [D_w; 0 I], taken once from :class:`KinematicParams`.

    For wheel i on leg j, with b = alpha_i + phi_j and k_i = 1 / (r_w cos alpha_i), row i of D_w is
    ``k_i [cos(b + theta), sin(b + theta), p_x sin b - p_y cos b, leg term]`` with the leg term
    ``-k_i l_i cos alpha_i`` in column 3 + j (exactly the formulas of ``wheel_jacobian``).
    """

    params: KinematicParams
    frame: Frame
    leg: tuple[int, int, int, int]
    alpha: tuple[float, float, float, float]
    offset: tuple[float, float, float, float]
    joint_x: tuple[float, float, float, float]
    k: tuple[float, float, float, float]
    leg_coef: tuple[float, float, float, float]

    @classmethod
    def from_params(cls, params: KinematicParams, frame: Frame = "base") -> ActuationModel:
        if frame not in ("base", "centre"):
            raise ValueError(f"frame must be 'base' or 'centre', got {frame!r}")
        k = tuple(1.0 / (params.wheel_radius * math.cos(a)) for a in params.alpha)
        leg_coef = tuple(-k[i] * params.offsets[i] * math.cos(params.alpha[i]) for i in range(N_WHEELS))
        return cls(
            params=params,
            frame=frame,
            leg=LEG_OF_WHEEL,  # type: ignore[arg-type]
            alpha=params.alpha,
            offset=params.offsets,
            joint_x=params.joint_x,
            k=k,  # type: ignore[arg-type]
            leg_coef=leg_coef,  # type: ignore[arg-type]
        )

    @classmethod
    def from_description(cls, desc: RobotDescription, frame: Frame = "base") -> ActuationModel:
        return cls.from_params(KinematicParams.from_description(desc), frame)

    def _wheel_positions(self, phi1: float, phi2: float) -> tuple[list[float], list[float]]:
        return self._positions((math.sin(phi1), math.sin(phi2)), (math.cos(phi1), math.cos(phi2)))

    def _positions(self, sines: tuple, cosines: tuple) -> tuple[list, list]:
        """Wheel positions from the legs' sines and cosines: floats, or arrays for a batch."""
        px = [self.joint_x[i] - self.offset[i] * sines[self.leg[i]] for i in range(N_WHEELS)]
        py = [self.offset[i] * cosines[self.leg[i]] for i in range(N_WHEELS)]
        if self.frame == "centre":
            cx = (px[0] + px[1] + px[2] + px[3]) / N_WHEELS
            cy = (py[0] + py[1] + py[2] + py[3]) / N_WHEELS
            px = [v - cx for v in px]
            py = [v - cy for v in py]
        return px, py

    def rates(self, x: Sequence[float], xdot: Sequence[float]) -> tuple[float, float, float, float, float, float]:
        """u_v = A(x) x' as six floats (wheel rates 1..4, leg rates 1, 2), without building A."""
        theta, phi1, phi2 = x[2], x[3], x[4]
        vx, vy, w, dphi1, dphi2 = xdot[0], xdot[1], xdot[2], xdot[3], xdot[4]
        px, py = self._wheel_positions(phi1, phi2)
        phis = (phi1, phi2)
        dphis = (dphi1, dphi2)
        out = [0.0, 0.0, 0.0, 0.0]
        for i in range(N_WHEELS):
            leg = self.leg[i]
            b = self.alpha[i] + phis[leg]
            k = self.k[i]
            ab = b + theta
            out[i] = (
                k * math.cos(ab) * vx
                + k * math.sin(ab) * vy
                + k * (px[i] * math.sin(b) - py[i] * math.cos(b)) * w
                + self.leg_coef[i] * dphis[leg]
            )
        return (out[0], out[1], out[2], out[3], dphi1, dphi2)

    def matrix(self, x: Sequence[float]) -> np.ndarray:
        """A(x) (6x5), from the same scalar formulas as :meth:`rates` (for checks and tools)."""
        theta, phi1, phi2 = float(x[2]), float(x[3]), float(x[4])
        px, py = self._wheel_positions(phi1, phi2)
        phis = (phi1, phi2)
        a = np.zeros((N_INPUT, N_STATE))
        for i in range(N_WHEELS):
            leg = self.leg[i]
            b = self.alpha[i] + phis[leg]
            k = self.k[i]
            a[i, 0] = k * math.cos(b + theta)
            a[i, 1] = k * math.sin(b + theta)
            a[i, 2] = k * (px[i] * math.sin(b) - py[i] * math.cos(b))
            a[i, 3 + leg] = self.leg_coef[i]
        a[4, 3] = 1.0
        a[5, 4] = 1.0
        return a

    def rates_batch(self, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        """u_v = A(x_n) x'_n for every row n of x, xdot (both (n, 5)); returns (n, 6)."""
        x = np.asarray(x, dtype=float)
        xdot = np.asarray(xdot, dtype=float)
        if x.ndim != 2 or x.shape[1] != N_STATE or xdot.shape != x.shape:
            raise ValueError(f"x and xdot must both be (n, {N_STATE}), got {x.shape} and {xdot.shape}")
        theta = x[:, 2]
        phis = (x[:, 3], x[:, 4])
        px, py = self._positions((np.sin(phis[0]), np.sin(phis[1])), (np.cos(phis[0]), np.cos(phis[1])))
        u = np.empty((x.shape[0], N_INPUT))
        for i in range(N_WHEELS):
            leg = self.leg[i]
            b = self.alpha[i] + phis[leg]
            k = self.k[i]
            u[:, i] = (
                k * np.cos(b + theta) * xdot[:, 0]
                + k * np.sin(b + theta) * xdot[:, 1]
                + k * (px[i] * np.sin(b) - py[i] * np.cos(b)) * xdot[:, 2]
                + self.leg_coef[i] * xdot[:, 3 + leg]
            )
        u[:, 4] = xdot[:, 3]
        u[:, 5] = xdot[:, 4]
        return u
