"""MIRRAX velocity kinematics (paper: Velocity Mapping and Appendix). Pure numpy, no I/O.

Conventions (SPEC.md section 1): x = [p_x, p_y, theta, phi_1, phi_2]; joint 1 (rear) at
(-l1, 0), joint 2 (front) at (+l1, 0) in F_b; a leg at phi points along u(phi) = (-sin phi, cos phi);
wheels 1, 2 sit on leg 1 at l3, l2 from its joint, wheels 3, 4 on leg 2 at l2, l3. Each wheel's
axle lies along its leg and it drives along (cos phi, sin phi).

Derivation, for wheel i on leg j with offset l along the leg and roller angle alpha:
the wheel-centre velocity in F_b is v = R(theta)^T [p_x', p_y'] + theta' e_z x p + phi_j' e_z x l u(phi_j)
(paper eq. v_base_wheel). The roller's no-slip direction s (its axis, at alpha from the drive
direction: angle b = alpha + phi_j in F_b) and the contact velocity v_c = v - r_w sigma' e_drive give
``v . s = r_w sigma' cos(alpha)``, so ``sigma' = (v . s) / (r_w cos alpha)``: the appendix's D_w with
E = diag(1 / (r_w cos alpha_i)) (the appendix prints r_w cos alpha_i; by units it is the inverse).
The roller rate follows from ``v_c . r = r_r psi'`` with r perpendicular to s: ``psi' = -(v . e_axle) /
(r_r cos alpha)``; only sideways motion of the wheel along its own axle turns the rollers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot_agent.description import RobotDescription

Frame = Literal["base", "centre"]

# Wheel i (0-based) sits on leg LEG_OF_WHEEL[i] (0 = leg 1, 1 = leg 2).
LEG_OF_WHEEL = (0, 0, 1, 1)
N_WHEELS = 4
N_STATE = 5  # [p_x, p_y, theta, phi_1, phi_2]
N_INPUT = 6  # [sigma_1' .. sigma_4', phi_1', phi_2']


class UnrealisableInput(ValueError):
    """A control input u_v outside the range space of A: no motion of x produces it."""


@dataclass(frozen=True, slots=True)
class KinematicParams:
    """The numbers the kinematics needs, taken once from the robot description."""

    l1: float
    offsets: tuple[float, float, float, float]  # wheel distance from its joint, wheels 1..4
    joint_x: tuple[float, float, float, float]  # x of each wheel's joint in F_b
    alpha: tuple[float, float, float, float]
    wheel_radius: float
    roller_radius: float

    @classmethod
    def from_description(cls, desc: RobotDescription) -> KinematicParams:
        g = desc.geometry
        return cls(
            l1=g.l1,
            offsets=g.wheel_offsets,
            joint_x=(-g.l1, -g.l1, g.l1, g.l1),
            alpha=g.roller_angles,
            wheel_radius=g.wheel_radius,
            roller_radius=g.roller_radius,
        )


def leg_direction(phi: float) -> np.ndarray:
    """u(phi): unit vector along a leg at joint angle phi, in F_b."""
    return np.array([-math.sin(phi), math.cos(phi)])


def wheel_positions(kp: KinematicParams, phi1: float, phi2: float) -> np.ndarray:
    """p_bw for wheels 1..4 in F_b (4x2, plan view)."""
    out = np.empty((N_WHEELS, 2))
    phis = (phi1, phi2)
    for i in range(N_WHEELS):
        phi = phis[LEG_OF_WHEEL[i]]
        out[i, 0] = kp.joint_x[i] - kp.offsets[i] * math.sin(phi)
        out[i, 1] = kp.offsets[i] * math.cos(phi)
    return out


def geometric_centre(kp: KinematicParams, phi1: float, phi2: float) -> np.ndarray:
    """p_br: F_r, the mean of the four wheel positions, in F_b."""
    return wheel_positions(kp, phi1, phi2).mean(axis=0)


def _reference_positions(kp: KinematicParams, phi1: float, phi2: float, frame: Frame) -> np.ndarray:
    p = wheel_positions(kp, phi1, phi2)
    if frame == "centre":
        p = p - p.mean(axis=0)
    elif frame != "base":
        raise ValueError(f"frame must be 'base' or 'centre', got {frame!r}")
    return p


def wheel_jacobian(kp: KinematicParams, x: np.ndarray, frame: Frame = "base") -> np.ndarray:
    """D_w (4x5): wheel rates sigma' from x' (inertial), about F_b or F_r.

    About F_r the paper replaces p_bw by p_rw = p_bw - p_br; theta' then turns the robot about
    its geometric centre, while a leg rate still moves the wheels about their joints.
    """
    theta, phi1, phi2 = float(x[2]), float(x[3]), float(x[4])
    p = _reference_positions(kp, phi1, phi2, frame)
    d = np.zeros((N_WHEELS, N_STATE))
    phis = (phi1, phi2)
    for i in range(N_WHEELS):
        leg = LEG_OF_WHEEL[i]
        alpha = kp.alpha[i]
        b = alpha + phis[leg]
        cb, sb = math.cos(b), math.sin(b)
        ca, sa = math.cos(b + theta), math.sin(b + theta)
        k = 1.0 / (kp.wheel_radius * math.cos(alpha))
        d[i, 0] = k * ca
        d[i, 1] = k * sa
        # (e_z x p) . s  with s = (cos b, sin b)
        d[i, 2] = k * (p[i, 0] * sb - p[i, 1] * cb)
        # (e_z x l u(phi)) . s = -l cos(alpha)
        d[i, 3 + leg] = -k * kp.offsets[i] * math.cos(alpha)
    return d


def roller_jacobian(kp: KinematicParams, x: np.ndarray, frame: Frame = "base") -> np.ndarray:
    """D_r (4x5): passive roller rates psi' from x', from the rolling constraint.

    Derived, not copied: the appendix's printed D_r leaves out the wheel-rotation term of v_c
    and flips the sign of the l s_alpha term in its third column (see tests/test_kinematics.py).
    """
    theta, phi1, phi2 = float(x[2]), float(x[3]), float(x[4])
    p = _reference_positions(kp, phi1, phi2, frame)
    d = np.zeros((N_WHEELS, N_STATE))
    phis = (phi1, phi2)
    for i in range(N_WHEELS):
        leg = LEG_OF_WHEEL[i]
        phi = phis[leg]
        alpha = kp.alpha[i]
        k = -1.0 / (kp.roller_radius * math.cos(alpha))
        # axle direction u(phi) in F_b, and in F_I for the translation columns
        ux, uy = -math.sin(phi), math.cos(phi)
        uix, uiy = -math.sin(phi + theta), math.cos(phi + theta)
        d[i, 0] = k * uix
        d[i, 1] = k * uiy
        d[i, 2] = k * (-p[i, 1] * ux + p[i, 0] * uy)
        # a leg rate moves its wheels perpendicular to the axle: no roller motion
        d[i, 3 + leg] = 0.0
    return d


def actuation_matrix(kp: KinematicParams, x: np.ndarray, frame: Frame = "base") -> np.ndarray:
    """A (6x5) = [D_w; 0 I]: u_v = A x' (paper eq. idk)."""
    a = np.zeros((N_INPUT, N_STATE))
    a[:N_WHEELS] = wheel_jacobian(kp, x, frame)
    a[4, 3] = 1.0
    a[5, 4] = 1.0
    return a


def forward_map(a: np.ndarray, u: np.ndarray, rtol: float = 1e-6, atol: float = 1e-9) -> np.ndarray:
    """x' = A^+ u_v, only for u_v in the range space of A (paper eq. fdk and the text after it).

    Raises :class:`UnrealisableInput` when the residual ``u - A A^+ u`` is larger than
    ``atol + rtol * |u|``: such wheel rates fight each other and no base motion explains them.
    """
    u = np.asarray(u, dtype=float)
    if u.shape != (a.shape[0],):
        raise ValueError(f"u_v must have {a.shape[0]} entries, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise UnrealisableInput("u_v contains NaN or infinite entries")
    xdot, *_ = np.linalg.lstsq(a, u, rcond=None)
    residual = float(np.linalg.norm(u - a @ xdot))
    if residual > atol + rtol * float(np.linalg.norm(u)):
        raise UnrealisableInput(
            f"u_v is not in the range of A (residual {residual:.3g} rad/s): "
            "the wheel rates are inconsistent with any rigid motion"
        )
    return xdot


def forward_map_least_squares(a: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, float]:
    """x' = A^+ u_v and the residual norm, for measured rates that carry noise or slip.

    For estimation (odometry), where measurement noise puts u_v slightly off the range of A and
    the best fit is what is wanted; control code uses :func:`forward_map`.
    """
    xdot, *_ = np.linalg.lstsq(a, np.asarray(u, dtype=float), rcond=None)
    return xdot, float(np.linalg.norm(u - a @ xdot))


def body_to_inertial(theta: float, v_body: np.ndarray) -> np.ndarray:
    """Rotate a planar body-frame velocity (v_x, v_y) into F_I."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c * v_body[0] - s * v_body[1], s * v_body[0] + c * v_body[1]])
