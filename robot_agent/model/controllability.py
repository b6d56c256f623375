"""Controllability at fixed legs (paper: Controllability, Velocity Jacobian). Pure numpy, no I/O.

W is the first three columns of D_w about F_b (the leg columns removed, as the paper does for
fixed configurations). The GSI (Liu 2000, via He 2019) is reported for all four wheels and each
three-wheel subset; Borisov's determinant for each subset, from the roller axis directions and
positions (both in F_b).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from robot_agent.model.kinematics import LEG_OF_WHEEL, KinematicParams, wheel_jacobian, wheel_positions

# Wheel sets, 0-based. The paper's c1..c4 are the triplets in this order; c5 is all four wheels.
TRIPLETS: tuple[tuple[int, ...], ...] = tuple(itertools.combinations(range(4), 3))
WHEEL_SETS: tuple[tuple[int, ...], ...] = TRIPLETS + ((0, 1, 2, 3),)


def set_label(wheels: tuple[int, ...]) -> str:
    """'1234', '123', ...: a wheel set named by its 1-based wheel numbers."""
    return "".join(str(i + 1) for i in wheels)


def _frobenius3(m: np.ndarray) -> float:
    return math.sqrt(float(np.trace(m @ m.T)) / 3.0)


def gsi(w: np.ndarray) -> float:
    """n_c = 1 / (||C|| ||C^-1||), C = W^T W, ||C|| = sqrt(Tr(C C^T) / 3). Zero if C is singular."""
    c = w.T @ w
    # A near-singular C means a lost direction of motion: the index is then 0, not a huge inverse.
    if np.linalg.cond(c) > 1e12:
        return 0.0
    return 1.0 / (_frobenius3(c) * _frobenius3(np.linalg.inv(c)))


def fixed_leg_jacobian(kp: KinematicParams, phi1: float, phi2: float) -> np.ndarray:
    """W (4x3): D_w about F_b at theta = 0 with the leg columns removed."""
    return wheel_jacobian(kp, np.array([0.0, 0.0, 0.0, phi1, phi2]), "base")[:, :3]


def gsi_by_set(kp: KinematicParams, phi1: float, phi2: float) -> dict[str, float]:
    """GSI for each wheel set: '123', '124', '134', '234' and '1234'."""
    w = fixed_leg_jacobian(kp, phi1, phi2)
    return {set_label(s): gsi(w[list(s)]) for s in WHEEL_SETS}


def borisov_matrix(kp: KinematicParams, phi1: float, phi2: float, wheels: tuple[int, ...]) -> np.ndarray:
    """Columns [alpha_i1; alpha_i2; J p_i . alpha_i] for the three given wheels (paper eq. borisov)."""
    p = wheel_positions(kp, phi1, phi2)
    phis = (phi1, phi2)
    cols = []
    for i in wheels:
        b = kp.alpha[i] + phis[LEG_OF_WHEEL[i]]
        axis = np.array([math.cos(b), math.sin(b)])  # roller axis direction in F_b
        jp = np.array([-p[i, 1], p[i, 0]])  # J p_i, J = [[0, -1], [1, 0]]
        cols.append([axis[0], axis[1], float(jp @ axis)])
    return np.array(cols).T


def borisov_dets(kp: KinematicParams, phi1: float, phi2: float) -> dict[str, float]:
    """|d_c| for the triplets (1,2,3), (1,2,4), (1,3,4), (2,3,4)."""
    return {set_label(s): abs(float(np.linalg.det(borisov_matrix(kp, phi1, phi2, s)))) for s in TRIPLETS}


@dataclass(frozen=True, slots=True)
class Controllability:
    gsi: dict[str, float]
    det: dict[str, float]

    @property
    def gsi_min(self) -> float:
        return min(self.gsi.values())

    @property
    def gsi_max(self) -> float:
        return max(self.gsi.values())

    @property
    def det_min(self) -> float:
        return min(self.det.values())

    @property
    def det_max(self) -> float:
        return max(self.det.values())


def controllability(kp: KinematicParams, phi1: float, phi2: float) -> Controllability:
    return Controllability(gsi_by_set(kp, phi1, phi2), borisov_dets(kp, phi1, phi2))


@dataclass(frozen=True, slots=True)
class ControllabilityMap:
    """Metrics over a grid of leg angles: arrays indexed [i_phi1, i_phi2]."""

    phi1: np.ndarray  # rad
    phi2: np.ndarray  # rad
    gsi: dict[str, np.ndarray]
    det: dict[str, np.ndarray]

    @property
    def gsi_min(self) -> np.ndarray:
        return np.min(np.stack(list(self.gsi.values())), axis=0)

    @property
    def gsi_max(self) -> np.ndarray:
        return np.max(np.stack(list(self.gsi.values())), axis=0)

    @property
    def det_min(self) -> np.ndarray:
        return np.min(np.stack(list(self.det.values())), axis=0)

    @property
    def det_max(self) -> np.ndarray:
        return np.max(np.stack(list(self.det.values())), axis=0)


def grid_angles(lo: float, hi: float, step_deg: float) -> np.ndarray:
    """Multiples of step_deg (in rad) that lie within [lo, hi] rad."""
    step = math.radians(step_deg)
    first, last = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
    return np.arange(first, last + 1) * step


def controllability_map(kp: KinematicParams, phi1: np.ndarray, phi2: np.ndarray) -> ControllabilityMap:
    """Evaluate every metric at every (phi1, phi2) of the grid."""
    shape = (len(phi1), len(phi2))
    gsi_maps = {set_label(s): np.zeros(shape) for s in WHEEL_SETS}
    det_maps = {set_label(s): np.zeros(shape) for s in TRIPLETS}
    for i, a in enumerate(phi1):
        for j, b in enumerate(phi2):
            c = controllability(kp, float(a), float(b))
            for k, v in c.gsi.items():
                gsi_maps[k][i, j] = v
            for k, v in c.det.items():
                det_maps[k][i, j] = v
    return ControllabilityMap(np.asarray(phi1), np.asarray(phi2), gsi_maps, det_maps)
