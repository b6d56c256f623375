"""MIRRAX Euler-Lagrange dynamics (paper: Dynamics, Eq 13-15). Pure numpy, no I/O.

Coordinates. q (13) = [p_x, p_y, theta, phi_1, phi_2, sigma_1..4, psi_1..4] as in the paper; the
reduced x (5) = q[:5]. p is the F_b origin (the body tube's centre) in F_I, theta the heading, so
every Jacobian here is the kinematics' ``frame="base"`` one (SPEC.md section 1). sigma_i is wheel i's
angle about its axle relative to its leg, psi_i the angle of its roller in contact about the
roller's own axis.

Bodies and inertias. The description gives Table I masses and SPEC.md section 1 places them; it
lacks inertias, so these come from the geometry as uniform solids (``LinkInertias``):
- body + arm (and any payload): a box 2 l1 long (joint to joint), tube_width x tube_height, at the
  F_b origin: I_zz = m ((2 l1)^2 + w^2) / 12 (the payload adds mass at the origin, no inertia);
- each joint: a point mass at its joint (the description has no joint geometry);
- each leg: a box l3 long (joint to outer wheel centre), tube_width x tube_height, centred at l3 / 2
  along the leg: I_zz = m (l3^2 + w^2) / 12;
- each wheel: a solid cylinder of wheel_radius and wheel_width at its centre, axle along its leg:
  spin I_a = m r^2 / 2 about the axle, I_t = m (3 r^2 + w^2) / 12 about a vertical diameter;
- each wheel's contacting roller: only its spin about its own axis is added (its mass is inside the
  wheel's cylinder), a solid cylinder of roller_radius and an assumed ``ROLLER_MASS``; without it the
  psi rows of M are zero and M is singular. The spin is taken as decoupled from the wheel's own
  rotation: the cross term I_r sigma' psi' cos(alpha) is dropped (sum_i I_r |sigma_i' psi_i'| is at
  most 0.22 % of the kinetic energy over random motions and configurations).

Kinetic energy. Body k has its centre at c_k = p + R(theta) r_k(phi) with r_k = joint + d_k u(phi_j)
(d_k its distance along leg j; constant for base bodies) and turns at theta' (+ phi_j' on a leg).
With J_k = dc_k/dq (2x13) and Omega_k = d(turn rate)/dq' (1x13):
    M = sum_k m_k J_k^T J_k + I_zz,k Omega_k^T Omega_k + I_a e_sigma e_sigma^T + I_r e_psi e_psi^T.
The wheel's angular velocity is (theta' + phi_j') e_z + sigma' e_axle with e_axle horizontal, so its
spin and turn terms do not couple. M depends on theta, phi_1, phi_2 only; with u' = J u and R' = R J
(J the planar quarter turn) dJ_k/dq is exact and C comes from the Christoffel symbols of M, exactly.

Constraints. [sigma'; psi'] = [D_w; D_r] x' gives Lambda = [[D_w; D_r], -I_8] with Lambda q' = 0 and
the null space N = [I_5; D_w; D_r]. Wheels out of contact: their rows leave Lambda; their sigma_i and
psi_i then couple to nothing (M is block diagonal in them), so they drop out of the base's reduced
dynamics: N has zero rows for them, their torque column of B_x is zero and their spin inertia leaves
M_x (``contact`` argument). B maps u_tau = [tau_sigma1..4, tau_phi1, tau_phi2] onto sigma and phi
(sigma and phi are relative angles: the reactions act on the leg and the body). Hence
B_x = N^T B = [D_w^T | (0; I_2)] = A^T exactly. Q = -diag(viscous coefficients) on sigma, phi, psi.
Reduced (paper): M_x = N^T M N, C_x = N^T C N + N^T M N', B_x = N^T B, Q_x = N^T Q N and
x'' = M_x^-1 (B_x u + Q_x x' - C_x x') (Eq 15).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.kinematics import (
    LEG_OF_WHEEL,
    N_INPUT,
    N_STATE,
    N_WHEELS,
    KinematicParams,
    roller_jacobian,
    wheel_jacobian,
)

N_Q = N_STATE + 2 * N_WHEELS  # 13
SIGMA = slice(N_STATE, N_STATE + N_WHEELS)  # q indices of sigma_1..4
PSI = slice(N_STATE + N_WHEELS, N_Q)  # q indices of psi_1..4
ALL_WHEELS: tuple[int, ...] = tuple(range(N_WHEELS))

# Assumed: the description has no roller mass. A 25 mm roller about 40 mm long of printed plastic,
# partly hollow, weighs some 20 g; only its spin about its own axis enters (see the docstring).
ROLLER_MASS = 0.02  # kg

_QUARTER_TURN = np.array([[0.0, -1.0], [1.0, 0.0]])


class DynamicsError(ValueError):
    """Arguments the dynamics cannot use (a bad wheel set, shapes, a non-positive step)."""


@dataclass(frozen=True, slots=True)
class LinkInertias:
    """Inertias from the geometry as uniform solids (the description has masses only), kg m^2."""

    body_zz: float  # body + arm box about the vertical through the F_b origin
    leg_zz: tuple[float, float]  # leg boxes about the vertical through their centres
    wheel_spin: float  # solid cylinder about its axle
    wheel_transverse: float  # solid cylinder about a diameter (the vertical, for a planar turn)
    roller_spin: float  # contacting roller about its own axis
    roller_mass: float  # kg, assumed (ROLLER_MASS)


@dataclass(frozen=True, slots=True)
class PlanarBody:
    """A rigid body of the kinetic energy: centre at joint + reach u(phi_leg) in F_b (leg None: fixed)."""

    name: str
    mass: float
    izz: float  # about the vertical through its centre
    leg: int | None  # None: moves with the base; 0 or 1: turns with leg 1 or 2
    anchor: tuple[float, float]  # F_b point: the centre (base body) or the leg's joint
    reach: float  # distance along the leg from its joint (0 for base bodies)


@dataclass(frozen=True, slots=True)
class ViscousFriction:
    """Viscous friction coefficients, N m s/rad (Q = -diag on sigma, phi, psi; none on p, theta).

    Assumed order-of-magnitude values: neither the paper nor the description gives any. Rolling
    without slip dissipates nothing at the contact, so the base coordinates carry none. The KCM
    rank does not depend on them (robot_agent/model/kcm.py proves it).
    """

    wheel: float = 0.01  # each wheel axle (gearbox and bearings)
    leg: float = 0.1  # each leg joint (3:1 gearing, ring gear)
    roller: float = 1e-5  # each roller bearing

    @classmethod
    def off(cls) -> ViscousFriction:
        return cls(0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class DynamicParams:
    """What the dynamics needs: the kinematics, the bodies of the kinetic energy and the spins."""

    kin: KinematicParams
    bodies: tuple[PlanarBody, ...]
    inertias: LinkInertias
    total_mass: float

    @classmethod
    def from_description(
        cls, desc: RobotDescription, payload_kg: float = 0.0, roller_mass: float = ROLLER_MASS
    ) -> DynamicParams:
        if not payload_kg >= 0:
            raise DynamicsError(f"payload must be >= 0 kg, got {payload_kg}")
        if not roller_mass > 0:
            raise DynamicsError(f"roller mass must be positive (else M is singular), got {roller_mass}")
        g, m = desc.geometry, desc.masses
        kin = KinematicParams.from_description(desc)
        w = g.tube_width  # the tube height sets no I_zz: a box's I_zz involves its length and width
        body_len = 2 * g.l1
        r, ww = g.wheel_radius, g.wheel_width
        inertias = LinkInertias(
            body_zz=m.body_arm * (body_len**2 + w**2) / 12,
            leg_zz=(m.legs[0] * (g.l3**2 + w**2) / 12, m.legs[1] * (g.l3**2 + w**2) / 12),
            wheel_spin=m.wheel * r**2 / 2,
            wheel_transverse=m.wheel * (3 * r**2 + ww**2) / 12,
            roller_spin=roller_mass * g.roller_radius**2 / 2,
            roller_mass=roller_mass,
        )
        joints = ((-g.l1, 0.0), (g.l1, 0.0))
        bodies = [PlanarBody("body_arm", m.body_arm + payload_kg, inertias.body_zz, None, (0.0, 0.0), 0.0)]
        for j in range(2):
            bodies.append(PlanarBody(f"joint_{j + 1}", m.joint, 0.0, None, joints[j], 0.0))
            bodies.append(PlanarBody(f"leg_{j + 1}", m.legs[j], inertias.leg_zz[j], j, joints[j], g.l3 / 2))
        for i in range(N_WHEELS):
            j = LEG_OF_WHEEL[i]
            bodies.append(
                PlanarBody(f"wheel_{i + 1}", m.wheel, inertias.wheel_transverse, j, joints[j], kin.offsets[i])
            )
        total = sum(b.mass for b in bodies)
        return cls(kin, tuple(bodies), inertias, total)


# -- contact sets ------------------------------------------------------------------------------


def check_contact(contact: Sequence[int]) -> tuple[int, ...]:
    """A wheel set (0-based, as controllability.WHEEL_SETS) sorted, or DynamicsError."""
    c = tuple(sorted(int(i) for i in contact))
    if len(set(c)) != len(c) or any(i not in ALL_WHEELS for i in c):
        raise DynamicsError(f"wheels in contact must be distinct of 0..3 (wheels 1..4), got {list(contact)}")
    return c


# -- kinetic energy: M(q), its derivatives, C(q, q') -------------------------------------------


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, slots=True)
class _BodyArrays:
    mass: np.ndarray  # (n,)
    izz: np.ndarray  # (n,)
    on_leg: np.ndarray  # (n, 2): 1 where body turns with leg j
    anchor: np.ndarray  # (n, 2)
    reach: np.ndarray  # (n,)


@functools.lru_cache(maxsize=32)
def _body_arrays(bodies: tuple[PlanarBody, ...]) -> _BodyArrays:
    on_leg = np.zeros((len(bodies), 2))
    for n, b in enumerate(bodies):
        if b.leg is not None:
            on_leg[n, b.leg] = 1.0
    return _BodyArrays(
        np.array([b.mass for b in bodies]),
        np.array([b.izz for b in bodies]),
        on_leg,
        np.array([b.anchor for b in bodies]),
        np.array([b.reach for b in bodies]),
    )


def _kinetic_blocks(params: DynamicParams, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The x-block of M (5x5) and of its derivatives G5[k, i, j] = dM_ij/dx_k (5x5x5), in one pass.

    Outside the x-block M is the constant diagonal of the wheel and roller spins. Per body (all at
    once): J = dc/dx (2x5) has columns I_2, R J r (theta) and d R J u (its leg's phi); with R' = R J
    and J J = -I, dJ/dtheta has -R r in the theta column and -d R u in the phi column, and
    dJ/dphi has -d R u in both.
    """
    ba = _body_arrays(params.bodies)
    n = len(ba.mass)
    rot = _rot(float(q[2]))
    phi = ba.on_leg @ q[3:5]  # each body's leg angle (0 for base bodies, whose reach is 0)
    u = np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    r = ba.anchor + ba.reach[:, None] * u
    r_i = r @ rot.T  # R r, per body
    u_i = u @ rot.T  # R u
    quarter = np.stack([-r_i[:, 1], r_i[:, 0]], axis=1)  # R J r = J R r
    cross = -ba.reach[:, None] * u_i  # -d R u
    jac = np.zeros((n, 2, N_STATE))
    jac[:, 0, 0] = jac[:, 1, 1] = 1.0
    jac[:, :, 2] = quarter
    leg_cols = ba.on_leg[:, None, :] * (ba.reach[:, None] * np.stack([-u_i[:, 1], u_i[:, 0]], axis=1))[:, :, None]
    jac[:, :, 3:5] = leg_cols
    turn = np.zeros((n, N_STATE))
    turn[:, 2] = 1.0
    turn[:, 3:5] = ba.on_leg
    m5 = np.einsum("b,bik,bil->kl", ba.mass, jac, jac) + np.einsum("b,bk,bl->kl", ba.izz, turn, turn)
    d_theta = np.zeros((n, 2, N_STATE))
    d_theta[:, :, 2] = -r_i
    d_theta[:, :, 3:5] = ba.on_leg[:, None, :] * cross[:, :, None]
    g5 = np.zeros((N_STATE, N_STATE, N_STATE))
    g5[2] = _sym_product(ba.mass, d_theta, jac)
    for j in range(2):
        d_phi = np.zeros((n, 2, N_STATE))
        d_phi[:, :, 2] = cross
        d_phi[:, :, 3 + j] = cross
        g5[3 + j] = _sym_product(ba.mass * ba.on_leg[:, j], d_phi, jac)
    return m5, g5


def _sym_product(mass: np.ndarray, dj: np.ndarray, jac: np.ndarray) -> np.ndarray:
    """sum_b m_b (dJ_b^T J_b + J_b^T dJ_b)."""
    half = np.einsum("b,bik,bil->kl", mass, dj, jac)
    return half + half.T


def _embed_mass(params: DynamicParams, m5: np.ndarray) -> np.ndarray:
    m = np.zeros((N_Q, N_Q))
    m[:N_STATE, :N_STATE] = m5
    idx = np.arange(N_WHEELS)
    m[SIGMA.start + idx, SIGMA.start + idx] = params.inertias.wheel_spin
    m[PSI.start + idx, PSI.start + idx] = params.inertias.roller_spin
    return m


def mass_matrix(params: DynamicParams, q: np.ndarray) -> np.ndarray:
    """M(q) (13x13) from the kinetic energy T = q'^T M q' / 2; symmetric positive definite."""
    return _embed_mass(params, _kinetic_blocks(params, _vector(q, N_Q, "q"))[0])


def mass_matrix_derivatives(params: DynamicParams, q: np.ndarray) -> np.ndarray:
    """dM/dq_k stacked as G[k, i, j] = dM_ij / dq_k (13x13x13); non-zero for theta, phi_1, phi_2 only."""
    g = np.zeros((N_Q, N_Q, N_Q))
    g[:N_STATE, :N_STATE, :N_STATE] = _kinetic_blocks(params, _vector(q, N_Q, "q"))[1]
    return g


def _christoffel(g: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """C_ij = sum_k (M_ij,k + M_ik,j - M_jk,i) q'_k / 2, for G[k, i, j] = M_ij,k."""
    t1 = np.einsum("kij,k->ij", g, qdot)
    t2 = np.einsum("jik,k->ij", g, qdot)
    t3 = np.einsum("ijk,k->ij", g, qdot)
    return 0.5 * (t1 + t2 - t3)


def coriolis_matrix(params: DynamicParams, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """C(q, q') (13x13) from the Christoffel symbols of M (non-zero in the x-block only).

    With this C, M' - 2C is skew-symmetric: the property that makes energy balance exact.
    """
    qdot = _vector(qdot, N_Q, "q'")
    c = np.zeros((N_Q, N_Q))
    c[:N_STATE, :N_STATE] = _christoffel(_kinetic_blocks(params, _vector(q, N_Q, "q"))[1], qdot[:N_STATE])
    return c


# -- constraints: Lambda, N, N' ------------------------------------------------------------------


def constraint_matrix(kp: KinematicParams, q: np.ndarray, contact: Sequence[int] = ALL_WHEELS) -> np.ndarray:
    """Lambda (2 n_c x 13) with Lambda q' = 0: rows sigma_i' = D_w,i x' then psi_i' = D_r,i x' (i in contact)."""
    q = _vector(q, N_Q, "q")
    c = list(check_contact(contact))
    x = q[:N_STATE]
    rows_w = np.zeros((len(c), N_Q))
    rows_r = np.zeros((len(c), N_Q))
    rows_w[:, :N_STATE] = wheel_jacobian(kp, x, "base")[c]
    rows_r[:, :N_STATE] = roller_jacobian(kp, x, "base")[c]
    for row, i in enumerate(c):
        rows_w[row, SIGMA.start + i] = -1.0
        rows_r[row, PSI.start + i] = -1.0
    return np.vstack([rows_w, rows_r])


def null_space(kp: KinematicParams, x: np.ndarray, contact: Sequence[int] = ALL_WHEELS) -> np.ndarray:
    """N (13x5) = [I_5; D_w; D_r], Lambda N = 0; zero rows for wheels out of contact (decoupled)."""
    x = _vector(x, N_STATE, "x")
    c = list(check_contact(contact))
    n = np.zeros((N_Q, N_STATE))
    n[:N_STATE] = np.eye(N_STATE)
    n[SIGMA.start + np.array(c, dtype=int)] = wheel_jacobian(kp, x, "base")[c]
    n[PSI.start + np.array(c, dtype=int)] = roller_jacobian(kp, x, "base")[c]
    return n


def jacobian_partials(kp: KinematicParams, x: np.ndarray) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """dD_w/dx_k and dD_r/dx_k for k = theta, phi_1, phi_2 (4x5 each), from the closed forms.

    Wheel i on leg j, b = alpha + phi_j, a = b + theta, k = 1 / (r_w cos alpha), l its offset:
    D_w,i = k [cos a, sin a, jx sin b - l cos alpha, -l cos alpha (col phi_j)];
    D_r,i = k_r [-sin c, cos c, jx cos phi_j, 0] with c = phi_j + theta, k_r = -1 / (r_r cos alpha).
    """
    x = _vector(x, N_STATE, "x")
    theta = float(x[2])
    dw = {k: np.zeros((N_WHEELS, N_STATE)) for k in (2, 3, 4)}
    dr = {k: np.zeros((N_WHEELS, N_STATE)) for k in (2, 3, 4)}
    for i in range(N_WHEELS):
        j = LEG_OF_WHEEL[i]
        phi, alpha, jx = float(x[3 + j]), kp.alpha[i], kp.joint_x[i]
        b = alpha + phi
        a, c = b + theta, phi + theta
        k = 1.0 / (kp.wheel_radius * math.cos(alpha))
        kr = -1.0 / (kp.roller_radius * math.cos(alpha))
        turn_w = np.array([-k * math.sin(a), k * math.cos(a)])  # d/da of k [cos a, sin a]
        turn_r = np.array([-kr * math.cos(c), -kr * math.sin(c)])  # d/dc of kr [-sin c, cos c]
        for var in (2, 3 + j):
            dw[var][i, :2] = turn_w
            dr[var][i, :2] = turn_r
        dw[3 + j][i, 2] = k * jx * math.cos(b)
        dr[3 + j][i, 2] = -kr * jx * math.sin(phi)
    return dw, dr


def null_space_rate(
    kp: KinematicParams, x: np.ndarray, xdot: np.ndarray, contact: Sequence[int] = ALL_WHEELS
) -> np.ndarray:
    """N' = dN/dt (13x5) = [0; D_w'; D_r'] along x', D' = sum_k dD/dx_k x'_k."""
    xdot = _vector(xdot, N_STATE, "x'")
    c = np.array(check_contact(contact), dtype=int)
    dw, dr = jacobian_partials(kp, x)
    nd = np.zeros((N_Q, N_STATE))
    nd[SIGMA.start + c] = sum(dw[k] * xdot[k] for k in dw)[c]
    nd[PSI.start + c] = sum(dr[k] * xdot[k] for k in dr)[c]
    return nd


# -- inputs and friction -----------------------------------------------------------------------


def input_matrix() -> np.ndarray:
    """B (13x6): u_tau = [tau_sigma1..4, tau_phi1, tau_phi2] onto sigma_1..4 and phi_1, phi_2."""
    b = np.zeros((N_Q, N_INPUT))
    for i in range(N_WHEELS):
        b[SIGMA.start + i, i] = 1.0
    b[3, 4] = 1.0
    b[4, 5] = 1.0
    return b


def friction_matrix(friction: ViscousFriction) -> np.ndarray:
    """Q (13x13) = -diag(0, 0, 0, b_leg x2, b_wheel x4, b_roller x4): generalised force Q q'."""
    for name in ("wheel", "leg", "roller"):
        v = getattr(friction, name)
        if not (math.isfinite(v) and v >= 0):
            raise DynamicsError(f"viscous friction {name} must be a finite number >= 0, got {v}")
    diag = np.zeros(N_Q)
    diag[3:5] = friction.leg
    diag[SIGMA] = friction.wheel
    diag[PSI] = friction.roller
    return -np.diag(diag)


# -- reduced dynamics (Eq 14-15) -----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ReducedDynamics:
    """M_x, C_x, B_x, Q_x at one (x, x'): M_x x'' + C_x x' = B_x u + Q_x x'."""

    m: np.ndarray  # 5x5
    c: np.ndarray  # 5x5
    b: np.ndarray  # 5x6
    q: np.ndarray  # 5x5

    def accelerations(self, xdot: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x'' = M_x^-1 (B_x u + Q_x x' - C_x x') (Eq 15)."""
        return np.linalg.solve(self.m, self.b @ u + self.q @ xdot - self.c @ xdot)


def _q_of(x: np.ndarray) -> np.ndarray:
    """A full q for x (sigma, psi zero: M depends on theta and phi only)."""
    q = np.zeros(N_Q)
    q[:N_STATE] = x
    return q


def reduced_dynamics(
    params: DynamicParams,
    x: np.ndarray,
    xdot: np.ndarray,
    friction: ViscousFriction | None = None,
    contact: Sequence[int] = ALL_WHEELS,
) -> ReducedDynamics:
    """M_x = N^T M N, C_x = N^T C N + N^T M N', B_x = N^T B, Q_x = N^T Q N (friction None: default)."""
    x = _vector(x, N_STATE, "x")
    xdot = _vector(xdot, N_STATE, "x'")
    friction = ViscousFriction() if friction is None else friction
    n = null_space(params.kin, x, contact)
    m5, g5 = _kinetic_blocks(params, _q_of(x))
    m = _embed_mass(params, m5)
    c = np.zeros((N_Q, N_Q))
    c[:N_STATE, :N_STATE] = _christoffel(g5, xdot)  # C's x-block needs only x' = q'[:5]
    nd = null_space_rate(params.kin, x, xdot, contact)
    return ReducedDynamics(
        m=n.T @ m @ n,
        c=n.T @ c @ n + n.T @ m @ nd,
        b=n.T @ input_matrix(),
        q=n.T @ friction_matrix(friction) @ n,
    )


def forward_dynamics(
    params: DynamicParams,
    x: np.ndarray,
    xdot: np.ndarray,
    u: np.ndarray,
    friction: ViscousFriction | None = None,
    contact: Sequence[int] = ALL_WHEELS,
) -> np.ndarray:
    """x'' for torques u_tau (6) at (x, x'): the paper's Eq 15."""
    u = _vector(u, N_INPUT, "u_tau")
    return reduced_dynamics(params, x, xdot, friction, contact).accelerations(np.asarray(xdot, float), u)


def kinetic_energy(
    params: DynamicParams, x: np.ndarray, xdot: np.ndarray, contact: Sequence[int] = ALL_WHEELS
) -> float:
    """T = x'^T M_x x' / 2: the whole robot's kinetic energy on the constraint (wheels in contact)."""
    xdot = _vector(xdot, N_STATE, "x'")
    n = null_space(params.kin, x, contact)
    return 0.5 * float(xdot @ (n.T @ mass_matrix(params, _q_of(x)) @ n) @ xdot)


def constrained_accelerations(
    params: DynamicParams,
    q: np.ndarray,
    qdot: np.ndarray,
    u: np.ndarray,
    friction: ViscousFriction | None = None,
    contact: Sequence[int] = ALL_WHEELS,
) -> tuple[np.ndarray, np.ndarray]:
    """q'' and the multipliers lambda of Eq 13 in all 13 coordinates, without N.

    Solves [[M, -Lambda^T], [Lambda, 0]] [q''; lambda] = [B u + Q q' - C q'; -Lambda' q'], the
    constraint differentiated once; Lambda' q' = [D' x' ; 0] (Lambda = [D, -I]). An independent route
    to the reduced dynamics, and lambda is the constraint force (N m on sigma_i, psi_i).
    """
    q = _vector(q, N_Q, "q")
    qdot = _vector(qdot, N_Q, "q'")
    u = _vector(u, N_INPUT, "u_tau")
    friction = ViscousFriction() if friction is None else friction
    c = list(check_contact(contact))
    x, xdot = q[:N_STATE], qdot[:N_STATE]
    lam = constraint_matrix(params.kin, q, c)
    dw, dr = jacobian_partials(params.kin, x)
    d_rate = np.vstack(
        [sum(dw[k] * xdot[k] for k in dw)[c], sum(dr[k] * xdot[k] for k in dr)[c]]
    )
    m = mass_matrix(params, q)
    rhs_force = input_matrix() @ u + friction_matrix(friction) @ qdot - coriolis_matrix(params, q, qdot) @ qdot
    nc = lam.shape[0]
    kkt = np.block([[m, -lam.T], [lam, np.zeros((nc, nc))]])
    sol = np.linalg.solve(kkt, np.concatenate([rhs_force, -d_rate @ xdot]))
    return sol[:N_Q], sol[N_Q:]


# -- integration -------------------------------------------------------------------------------

Rhs = Callable[[float, np.ndarray], np.ndarray]


def rk4_step(f: Rhs, t: float, y: np.ndarray, dt: float) -> np.ndarray:
    """One classical Runge-Kutta step of y' = f(t, y)."""
    k1 = f(t, y)
    k2 = f(t + dt / 2, y + dt / 2 * k1)
    k3 = f(t + dt / 2, y + dt / 2 * k2)
    k4 = f(t + dt, y + dt * k3)
    return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


Torques = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


def simulate(
    params: DynamicParams,
    x0: np.ndarray,
    xdot0: np.ndarray,
    torques: Torques,
    duration: float,
    dt: float,
    friction: ViscousFriction | None = None,
    contact: Sequence[int] = ALL_WHEELS,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate Eq 15 by RK4 with u_tau = torques(t, x, x') (6); returns times and [x, x'] rows.

    The wheel and roller angles follow by integrating [D_w; D_r] x' alongside: they are the last
    8 columns of the returned state (sigma_1..4, psi_1..4 from zero), 18 columns in all.
    """
    if not (dt > 0 and duration >= 0):
        raise DynamicsError(f"need dt > 0 and duration >= 0, got dt={dt}, duration={duration}")
    c = check_contact(contact)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        x, xd = y[:N_STATE], y[N_STATE : 2 * N_STATE]
        xdd = forward_dynamics(params, x, xd, torques(t, x, xd), friction, c)
        spins = null_space(params.kin, x, c)[N_STATE:] @ xd
        return np.concatenate([xd, xdd, spins])

    steps = int(round(duration / dt))
    y = np.concatenate([_vector(x0, N_STATE, "x0"), _vector(xdot0, N_STATE, "x'0"), np.zeros(2 * N_WHEELS)])
    out = np.empty((steps + 1, y.size))
    out[0] = y
    for s in range(steps):
        y = rk4_step(rhs, s * dt, y, dt)
        out[s + 1] = y
    return np.arange(steps + 1) * dt, out


def _vector(v: np.ndarray, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise DynamicsError(f"{name} must have {n} entries, got shape {a.shape}")
    return a
