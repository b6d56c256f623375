"""Kinematic controllability by the Kalman controllability matrix (paper: Linearised Dynamics, Eq 22).

Pure numpy, no I/O. State z = [x, x'] (10). At an equilibrium (x' = 0, u = 0) of the forward
dynamics D(x, x', u) = M_x^-1 (B_x u + Q_x x' - C_x x') (robot_agent/model/dynamics.py, Eq 15):
dD/dx = 0 (D vanishes there for every x), dD/dx' = M_x^-1 Q_x (C_x x' is quadratic in x'), and
dD/du = M_x^-1 B_x, so
    A_L = [[0, I], [0, F]], B_L = [[0], [G]],  F = M_x^-1 Q_x, G = M_x^-1 B_x,
and ctrb = [B_L, A_L B_L, ..., A_L^9 B_L] (10 x 60).

Closed form. rank(ctrb) = 10 iff rank(B_x) = 5, whatever the friction:
- if G has full row rank, [B_L, A_L B_L] = [[0, G], [G, F G]] already has rank 10;
- if v^T B_x = 0 for some v != 0, then w = (-Q_x v, M_x v) satisfies w^T A_L = 0 and w^T B_L = 0
  (Popov-Belevitch-Hautus at lambda = 0): the momentum along v, less the friction impulse, is
  conserved whatever the torques. In general 2 rank(B_x) <= rank(ctrb) <= 5 + rank(B_x); with the
  friction off (F = 0) rank(ctrb) = 2 rank(B_x) exactly.
And B_x = N^T B = [D_w^T | (0; I_2)] = A^T (the wheel torques enter through D_w^T, the leg torques
straight onto phi), so rank(B_x) = 2 + rank(W) with W the contacting wheels' rows of D_w's first
three columns. For three wheels W = diag(1 / (r_w cos alpha_i)) Borisov^T (rotated by theta), so the
KCM loses rank exactly where that triplet's Borisov determinant vanishes.

Wheels in contact (``contact``): a lifted wheel gives no torque into the base and no constraint; its
torque column of B_x is zero and its constraint rows leave Lambda (dynamics.py). The state stays 10.

Numerical rank. Powers of A_L make ctrb badly scaled (metres against radians, s^-k per block), so
its rank is taken after exact equilibration: rows and columns divided by powers of two (no rounding)
until each non-zero row and column has max-abs near 1; rank and zero pattern are unchanged. Singular
values are reported relative to the largest. A value counts as zero below
    tol = max(m, n) eps kappa(M_x) n_blocks,
the size of the rounding error of the computed matrix (Weyl: singular values move by at most the
norm of the perturbation): max(m, n) eps for the SVD itself (LAPACK's bound, numpy's default),
kappa(M_x) for the linear solves that form F and G, and one more relative error per power of A_L.
On this robot kappa(M_x) is 106-528 over the grid and tol 1.4e-11 to 7.0e-11, while exact zeros
come out below 1e-16 and the smallest non-zero value over the 5 deg grid is 1.9e-8 (a triplet whose
determinant is 1.4e-6 there): eight decades of gap, checked in tests/test_kcm.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from robot_agent.model.controllability import WHEEL_SETS, set_label
from robot_agent.model.dynamics import (
    ALL_WHEELS,
    N_Q,
    DynamicParams,
    ViscousFriction,
    check_contact,
    friction_matrix,
    input_matrix,
    mass_matrix,
    null_space,
)
from robot_agent.model.kinematics import N_INPUT, N_STATE

STATE_DIM = 2 * N_STATE  # 10
N_BLOCKS = STATE_DIM  # B_L, A_L B_L, ..., A_L^9 B_L
_EQUILIBRATION_SWEEPS = 4  # Ruiz sweeps; each halves the log-spread of row and column sizes


@dataclass(frozen=True, slots=True)
class Linearisation:
    """z' = A_L z + B_L u_tau about an equilibrium, and the reduced matrices behind it."""

    a: np.ndarray  # 10x10
    b: np.ndarray  # 10x6
    m_x: np.ndarray  # 5x5
    b_x: np.ndarray  # 5x6
    q_x: np.ndarray  # 5x5


def linearise(
    params: DynamicParams,
    x: np.ndarray,
    friction: ViscousFriction | None = None,
    contact: Sequence[int] = ALL_WHEELS,
) -> Linearisation:
    """A_L, B_L at rest at x (Eq 22); friction None means the default ViscousFriction()."""
    x = np.asarray(x, dtype=float)
    return _linearise(params, x, _full_mass_matrix(params, x), friction, contact)


def _full_mass_matrix(params: DynamicParams, x: np.ndarray) -> np.ndarray:
    q = np.zeros(N_Q)
    q[:N_STATE] = x  # M depends on theta, phi only: sigma, psi may be zero
    return mass_matrix(params, q)


def _linearise(
    params: DynamicParams,
    x: np.ndarray,
    m_full: np.ndarray,
    friction: ViscousFriction | None,
    contact: Sequence[int],
) -> Linearisation:
    friction = ViscousFriction() if friction is None else friction
    n = null_space(params.kin, x, contact)
    m_x = n.T @ m_full @ n
    b_x = n.T @ input_matrix()
    q_x = n.T @ friction_matrix(friction) @ n
    a = np.zeros((STATE_DIM, STATE_DIM))
    a[:N_STATE, N_STATE:] = np.eye(N_STATE)
    a[N_STATE:, N_STATE:] = np.linalg.solve(m_x, q_x)
    b = np.zeros((STATE_DIM, N_INPUT))
    b[N_STATE:] = np.linalg.solve(m_x, b_x)
    return Linearisation(a, b, m_x, b_x, q_x)


def controllability_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[B, A B, ..., A^(n-1) B] for n = the state dimension."""
    blocks = [b]
    for _ in range(a.shape[0] - 1):
        blocks.append(a @ blocks[-1])
    return np.hstack(blocks)


def _power_of_two(v: np.ndarray) -> np.ndarray:
    return np.exp2(np.round(np.log2(v)))


def equilibrate(k: np.ndarray) -> np.ndarray:
    """D_r K D_c with power-of-two diagonals (exact in floating point): rows, columns near unit max-abs."""
    k = np.array(k, dtype=float)
    for _ in range(_EQUILIBRATION_SWEEPS):
        rows = np.max(np.abs(k), axis=1)
        k /= _power_of_two(np.sqrt(np.where(rows > 0, rows, 1.0)))[:, None]
        cols = np.max(np.abs(k), axis=0)
        k /= _power_of_two(np.sqrt(np.where(cols > 0, cols, 1.0)))[None, :]
    return k


def rank_tolerance(shape: tuple[int, int], m_x_condition: float, blocks: int = N_BLOCKS) -> float:
    """Relative singular value below which the computed ctrb cannot tell it from zero (docstring)."""
    return max(shape) * np.finfo(float).eps * m_x_condition * blocks


@dataclass(frozen=True, slots=True)
class KcmResult:
    """The KCM at one configuration for one set of wheels in contact."""

    wheels: tuple[int, ...]  # 0-based
    rank: int
    state_dim: int
    singular_values: tuple[float, ...]  # of the equilibrated ctrb, relative to the largest
    tolerance: float  # relative; singular values below it count as zero
    rank_bx: int  # rank of the restricted B_x (the closed form: rank 10 iff 5)

    @property
    def label(self) -> str:
        return set_label(self.wheels)

    @property
    def sigma_min(self) -> float:
        """The smallest of the first state_dim singular values (0 when rank-deficient to round-off)."""
        return self.singular_values[self.state_dim - 1]

    @property
    def full_rank(self) -> bool:
        return self.rank == self.state_dim


def matrix_rank(m: np.ndarray, rel_tol: float) -> int:
    """Number of singular values above rel_tol times the largest (0 for a zero matrix)."""
    s = np.linalg.svd(m, compute_uv=False)
    return int(np.sum(s > rel_tol * s[0])) if s.size and s[0] > 0 else 0


def kcm(
    params: DynamicParams,
    phi1: float,
    phi2: float,
    contact: Sequence[int] = ALL_WHEELS,
    friction: ViscousFriction | None = None,
    theta: float = 0.0,
) -> KcmResult:
    """Rank of ctrb(A_L, B_L) at rest with legs (phi1, phi2) rad and the given wheels in contact."""
    x = np.array([0.0, 0.0, theta, phi1, phi2])
    return _kcm(params, x, _full_mass_matrix(params, x), check_contact(contact), friction)


def _kcm(
    params: DynamicParams,
    x: np.ndarray,
    m_full: np.ndarray,
    wheels: tuple[int, ...],
    friction: ViscousFriction | None,
) -> KcmResult:
    lin = _linearise(params, x, m_full, friction, wheels)
    k = equilibrate(controllability_matrix(lin.a, lin.b))
    s = np.linalg.svd(k, compute_uv=False)
    rel = s / s[0]
    tol = rank_tolerance(k.shape, float(np.linalg.cond(lin.m_x)))
    # B_x is a handful of trig terms per entry (relative error a few eps): the SVD bound suffices,
    # with the same per-power allowance as the ctrb for margin.
    rank_bx = matrix_rank(lin.b_x, max(lin.b_x.shape) * np.finfo(float).eps * N_BLOCKS)
    return KcmResult(wheels, int(np.sum(rel > tol)), STATE_DIM, tuple(float(v) for v in rel), tol, rank_bx)


def kcm_by_set(
    params: DynamicParams,
    phi1: float,
    phi2: float,
    friction: ViscousFriction | None = None,
    theta: float = 0.0,
) -> dict[str, KcmResult]:
    """The KCM for every wheel set: '123', '124', '134', '234' and '1234' (controllability.WHEEL_SETS)."""
    x = np.array([0.0, 0.0, theta, phi1, phi2])
    m_full = _full_mass_matrix(params, x)  # one M for the five sets: contact changes N only
    return {set_label(s): _kcm(params, x, m_full, s, friction) for s in WHEEL_SETS}


@dataclass(frozen=True, slots=True)
class KcmMap:
    """KCM rank and smallest relative singular value over a grid: arrays indexed [i_phi1, i_phi2]."""

    phi1: np.ndarray  # rad
    phi2: np.ndarray  # rad
    rank: dict[str, np.ndarray]  # by wheel set label
    sigma_min: dict[str, np.ndarray]
    rank_bx: dict[str, np.ndarray]

    def drops(self, label: str) -> list[tuple[float, float]]:
        """(phi1, phi2) rad of the grid points where the set's rank is below STATE_DIM."""
        i, j = np.nonzero(self.rank[label] < STATE_DIM)
        return [(float(self.phi1[a]), float(self.phi2[b])) for a, b in zip(i, j)]


Progress = Callable[[int, int], None]


def kcm_map(
    params: DynamicParams,
    phi1: np.ndarray,
    phi2: np.ndarray,
    friction: ViscousFriction | None = None,
    progress: Progress | None = None,
) -> KcmMap:
    """Every wheel set's KCM at every (phi1, phi2) of the grid (theta = 0; the rank does not depend on it)."""
    shape = (len(phi1), len(phi2))
    labels = [set_label(s) for s in WHEEL_SETS]
    rank = {k: np.zeros(shape, dtype=int) for k in labels}
    sigma = {k: np.zeros(shape) for k in labels}
    rank_bx = {k: np.zeros(shape, dtype=int) for k in labels}
    for i, a in enumerate(phi1):
        for j, b in enumerate(phi2):
            for k, r in kcm_by_set(params, float(a), float(b), friction).items():
                rank[k][i, j] = r.rank
                sigma[k][i, j] = r.sigma_min
                rank_bx[k][i, j] = r.rank_bx
        if progress is not None:
            progress(i + 1, len(phi1))
    return KcmMap(np.asarray(phi1), np.asarray(phi2), rank, sigma, rank_bx)


def degrees(pairs: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """(phi1, phi2) pairs from rad to deg, rounded to 0.1 deg for reports."""
    return [(round(math.degrees(a), 1), round(math.degrees(b), 1)) for a, b in pairs]
