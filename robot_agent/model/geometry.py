"""Plan-view geometry and mass properties of a MIRRAX configuration. Pure numpy, no I/O.

The outline is the union of rectangles of SPEC.md section 1 (body, legs, wheels); the footprint
width is the minimum width of its convex hull, which decides whether the robot fits a port or a
corridor.

Mass properties (paper: Mass Balance; masses from Table I via ``[masses]``) are point masses in F_b
in 3D: x forward, y left, z up from F_b's origin, which is on the body tube's axis, ``wheel_radius``
above the floor (robot_agent/sim/clearance.py). Joints, legs (at mid-leg), wheels (at their
centres) and counter-masses (at the leg ends, ``l3 + counter_mass_offset`` out) lie on that axle
line, z = 0. The arm is a lever from ``arm.pivot``, ``lever_length`` long, at elevation e along
d(e) = (cos e, 0, sin e) (tf_tree's ``arm_lift`` about (0, -1, 0): 0 lowered along +x, + raises
it towards +z); the parallel linkage keeps the head upright, so:

- arm (part of ``body_arm``): pivot + f L d(e) + (0, 0, h), f = ``arm_com_fraction``,
  h = ``arm_com_height``;
- payload: on the lever's end (paper: Hardware Design), pivot + L d(e);
- body (``body_arm - arm``): on the tube axis, placed so that body and lowered arm together have
  their plan CoM at the F_b origin (SPEC section 1 puts body+arm there, for the stowed robot of
  Table I). Lowered and unloaded, the plan CoM is therefore the planar model's.

Counter-mass (paper: Mass Balance): m on each leg end q1, q2 (plan view), robot mass M with CoM
p, F_r = c. With a = M (p - c) and d = q1 + q2 - 2c, the CoM with the masses is
c + (a + m d) / (M + 2m). The mass that cancels the offset along d is m = -a.d / d.d; the part of
a across d stays, no equal masses on the leg ends can remove it. Since c = (j1 + j2) / 2 +
(l2 + l3) / 4 (u1 + u2) and q_i = j_i + (l3 + offset) u_i, d = (l3 + offset - (l2 + l3) / 2)
(u1 + u2): it vanishes exactly when the legs are antiparallel (every Z shape, the straight line
among them), where equal masses cannot move the CoM relative to F_r at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.kinematics import LEG_OF_WHEEL, KinematicParams, leg_direction, wheel_positions

# The straight-line configuration, from the frame conventions (SPEC.md section 1): both legs
# along the body axis, leg 1 pointing back and leg 2 forward.
STRAIGHT_LINE = (math.pi / 2, -math.pi / 2)


# Slack for comparing angles that came from degrees: radians(80) - pi / 2 is a few ulps more than
# radians(10) in magnitude, so an exact comparison would let the documented inclusive boundary
# through. 1e-9 rad (6e-8 deg) is far below any joint's resolution (a leg tick is 0.03 deg).
ANGLE_TOLERANCE_RAD = 1e-9


def in_straight_line(phi1: float, phi2: float, guard: float) -> bool:
    """Both legs within ``guard`` (rad, inclusive, to ANGLE_TOLERANCE_RAD) of the straight line (+90, -90) deg."""
    limit = guard + ANGLE_TOLERANCE_RAD
    return abs(phi1 - STRAIGHT_LINE[0]) <= limit and abs(phi2 - STRAIGHT_LINE[1]) <= limit


@dataclass(frozen=True, slots=True)
class Rect:
    """An oriented rectangle in the plane: centre, unit direction of its length, length, width."""

    name: str
    centre: np.ndarray
    direction: np.ndarray
    length: float
    width: float

    def corners(self) -> np.ndarray:
        d = self.direction * (self.length / 2)
        n = np.array([-self.direction[1], self.direction[0]]) * (self.width / 2)
        c = self.centre
        return np.array([c - d - n, c + d - n, c + d + n, c - d + n])


def joint_positions(desc: RobotDescription) -> np.ndarray:
    """Leg joints 1, 2 in F_b (2x2)."""
    l1 = desc.geometry.l1
    return np.array([[-l1, 0.0], [l1, 0.0]])


def outline(desc: RobotDescription, phi1: float, phi2: float) -> list[Rect]:
    """The plan-view outline in F_b as rectangles: body, leg 1, leg 2, wheels 1..4."""
    g = desc.geometry
    kp = KinematicParams.from_description(desc)
    joints = joint_positions(desc)
    rects = [Rect("body", np.zeros(2), np.array([1.0, 0.0]), 2 * g.l1, g.tube_width)]
    for leg, phi in enumerate((phi1, phi2)):
        u = leg_direction(phi)
        rects.append(Rect(f"leg_{leg + 1}", joints[leg] + u * g.l3 / 2, u, g.l3, g.tube_width))
    for i, p in enumerate(wheel_positions(kp, phi1, phi2)):
        phi = (phi1, phi2)[LEG_OF_WHEEL[i]]
        drive = np.array([math.cos(phi), math.sin(phi)])
        rects.append(Rect(f"wheel_{i + 1}", p, drive, g.wheel_length, g.wheel_width))
    return rects


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2D points, counter-clockwise, no repeated end point (Andrew's monotone chain)."""
    pts = np.unique(np.asarray(points, dtype=float), axis=0)
    if len(pts) <= 2:
        return pts

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-12:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-12:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def minimum_width(points: np.ndarray) -> float:
    """Minimum width of a point set over all directions (rotating calipers on its hull)."""
    hull = convex_hull(points)
    if len(hull) < 3:
        return 0.0  # collinear points have no width across their line
    best = math.inf
    for i in range(len(hull)):
        a, b = hull[i], hull[(i + 1) % len(hull)]
        edge = b - a
        n = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
        best = min(best, float(np.max((hull - a) @ n) - np.min((hull - a) @ n)))
    return best


def footprint_width(desc: RobotDescription, phi1: float, phi2: float) -> float:
    """Minimum width of the plan-view outline: what must fit through a port or corridor."""
    corners = np.vstack([r.corners() for r in outline(desc, phi1, phi2)])
    return minimum_width(corners)


class MassInputError(ValueError):
    """A lift, payload, counter-mass or leg angle the mass model cannot take; the message names it."""


@dataclass(frozen=True, slots=True)
class PointMass:
    name: str
    mass: float
    position: np.ndarray  # (3,) in F_b, m

    @property
    def xy(self) -> np.ndarray:
        """The plan-view position (2,)."""
        return self.position[:2]


@dataclass(frozen=True, slots=True)
class MassProperties:
    total_kg: float
    com: np.ndarray  # (3,) in F_b, metres (x forward, y left, z up from the F_b origin)
    masses: tuple[PointMass, ...]


def lever_direction(lift_rad: float) -> np.ndarray:
    """d(e): unit vector along the arm's lever in F_b at elevation ``lift_rad``."""
    return np.array([math.cos(lift_rad), 0.0, math.sin(lift_rad)])


def lever_tip(desc: RobotDescription, lift_rad: float) -> np.ndarray:
    """The lever's end (the pan unit's base, where the payload sits) in F_b (3,)."""
    return np.asarray(desc.arm.pivot, dtype=float) + desc.arm.lever_length * lever_direction(lift_rad)


def _arm_com(desc: RobotDescription, lift_rad: float) -> np.ndarray:
    m, arm = desc.masses, desc.arm
    along = m.arm_com_fraction * arm.lever_length * lever_direction(lift_rad)
    return np.asarray(arm.pivot, dtype=float) + along + np.array([0.0, 0.0, m.arm_com_height])


def _check_inputs(desc: RobotDescription, phi1: float, phi2: float, lift_rad: float, payload_kg: float,
                  counter_mass_kg: float) -> None:
    for name, value in (("leg 1 angle", phi1), ("leg 2 angle", phi2), ("arm lift", lift_rad),
                        ("payload", payload_kg), ("counter-mass", counter_mass_kg)):
        if not math.isfinite(value):
            raise MassInputError(f"{name} is not a finite number ({value})")
    lim = desc.limits.arm_lift_deg
    lo, hi = math.radians(lim.lo), math.radians(lim.hi)
    if not lo - ANGLE_TOLERANCE_RAD <= lift_rad <= hi + ANGLE_TOLERANCE_RAD:
        raise MassInputError(f"arm lift {math.degrees(lift_rad):.1f} deg is outside its limit "
                             f"[{lim.lo:.1f}, {lim.hi:.1f}] deg")
    if not 0.0 <= payload_kg <= desc.masses.max_payload:
        raise MassInputError(f"payload {payload_kg:g} kg is outside [0, {desc.masses.max_payload:g}] kg "
                             "(the arm's rating)")
    if counter_mass_kg < 0:
        raise MassInputError(f"counter-mass {counter_mass_kg:g} kg per leg must be >= 0")


def mass_properties(desc: RobotDescription, phi1: float, phi2: float, *, lift_rad: float = 0.0,
                    payload_kg: float = 0.0, counter_mass_kg: float = 0.0) -> MassProperties:
    """The robot's point masses, total and CoM in F_b at legs (phi1, phi2) and arm lift (rad).

    ``payload_kg`` sits on the lever's end; ``counter_mass_kg`` is per leg, at each leg's end.
    Raises :class:`MassInputError` for a lift outside its limit, a payload outside
    [0, max_payload], a negative counter-mass or a non-finite value.
    """
    _check_inputs(desc, phi1, phi2, lift_rad, payload_kg, counter_mass_kg)
    m, g = desc.masses, desc.geometry

    def at(xy: np.ndarray) -> np.ndarray:  # a plan position on the axle line (z = 0)
        return np.array([xy[0], xy[1], 0.0])

    # The body alone balances the lowered arm's plan moment about the F_b origin (module docstring).
    body_xy = -m.arm * _arm_com(desc, 0.0)[:2] / m.body
    masses = [PointMass("body", m.body, at(body_xy)), PointMass("arm", m.arm, _arm_com(desc, lift_rad))]
    if payload_kg > 0:
        masses.append(PointMass("payload", payload_kg, lever_tip(desc, lift_rad)))
    joints = joint_positions(desc)
    for leg, phi in enumerate((phi1, phi2)):
        masses.append(PointMass(f"joint_{leg + 1}", m.joint, at(joints[leg])))
        masses.append(PointMass(f"leg_{leg + 1}", m.legs[leg], at(joints[leg] + leg_direction(phi) * g.l3 / 2)))
    for i, p in enumerate(wheel_positions(KinematicParams.from_description(desc), phi1, phi2)):
        masses.append(PointMass(f"wheel_{i + 1}", m.wheel, at(p)))
    if counter_mass_kg > 0:
        for leg, q in enumerate(counter_mass_mounts(desc, phi1, phi2)):
            masses.append(PointMass(f"counter_mass_{leg + 1}", counter_mass_kg, at(q)))
    total = sum(pm.mass for pm in masses)
    return MassProperties(total, centre_of_mass(masses), tuple(masses))


def point_masses(desc: RobotDescription, phi1: float, phi2: float, payload_kg: float = 0.0, *,
                 lift_rad: float = 0.0, counter_mass_kg: float = 0.0) -> list[PointMass]:
    """The robot as point masses in F_b (see :func:`mass_properties`)."""
    props = mass_properties(desc, phi1, phi2, lift_rad=lift_rad, payload_kg=payload_kg,
                            counter_mass_kg=counter_mass_kg)
    return list(props.masses)


def centre_of_mass(masses: list[PointMass] | tuple[PointMass, ...]) -> np.ndarray:
    """The mass-weighted mean of the positions (3,)."""
    total = sum(pm.mass for pm in masses)
    return sum(pm.mass * pm.position for pm in masses) / total


def counter_mass_mounts(desc: RobotDescription, phi1: float, phi2: float) -> np.ndarray:
    """Counter-mass mount points (the leg ends, l3 + offset from each joint) in F_b (2x2, plan)."""
    g = desc.geometry
    joints = joint_positions(desc)
    reach = g.l3 + g.counter_mass_offset
    return np.array([joints[leg] + leg_direction(phi) * reach for leg, phi in enumerate((phi1, phi2))])


# "Balanced": the CoM within this of F_r (plan view). The model knows the CoM no better: Table I's
# masses are rounded to 0.1 kg, and +-0.05 kg in each leg, joint and the body moves the CoM at the U
# by 1.1-1.4 mm apiece, 2.6 mm root-sum-square and 6 mm at worst; the legs' contents (battery, PC)
# are lumped at mid-leg. The same tolerance judges what equal masses leave behind.
BALANCE_TOLERANCE_M = 0.005
# |q1 + q2 - 2c| below this (m) is zero: the legs are antiparallel, up to rounding.
_LEVER_EPS_M = 1e-9

CounterMassStatus = Literal["balanced", "needs_mass", "cannot_balance"]


@dataclass(frozen=True, slots=True)
class CounterMass:
    """Equal counter-mass on each leg end that puts the CoM on F_r, or why there is none."""

    kg_per_leg: float | None  # None when it cannot be balanced this way; 0 when already balanced
    status: CounterMassStatus
    residual_m: float  # CoM distance from F_r (plan view) after adding kg_per_leg (none added if None)
    reason: str  # one line, for the operator


def solve_counter_mass(total_kg: float, com_xy: np.ndarray, mounts: np.ndarray, centre: np.ndarray, *,
                       wheels_in_line: bool, tolerance_m: float = BALANCE_TOLERANCE_M) -> CounterMass:
    """Equal mass m on mounts q1, q2 for a robot of ``total_kg`` with plan CoM ``com_xy``, against
    F_r = ``centre`` (module docstring: m = -a.d / d.d). The checks, in order: wheels in one line
    (no support area: cannot), CoM already within ``tolerance_m`` (balanced), d = 0 (cannot), m < 0
    (cannot), what is left across d beyond ``tolerance_m`` (cannot); otherwise needs_mass."""
    offset = np.asarray(com_xy, dtype=float) - centre
    off = float(np.linalg.norm(offset))
    mm, tol_mm = off * 1e3, tolerance_m * 1e3
    if wheels_in_line:
        return CounterMass(None, "cannot_balance", off,
                           "the wheels are in one line (the straight line): there is no support area, and masses "
                           "on the leg ends, on that line too, cannot move the CoM off it")
    if off <= tolerance_m:
        return CounterMass(0.0, "balanced", off,
                           f"the CoM is {mm:.1f} mm from F_r, within {tol_mm:g} mm: no counter-mass needed")
    d = np.asarray(mounts, dtype=float).sum(axis=0) - 2 * centre
    if float(np.linalg.norm(d)) < _LEVER_EPS_M:
        return CounterMass(None, "cannot_balance", off,
                           f"the leg ends are symmetric about F_r (legs antiparallel, q1 + q2 = 2c): equal masses "
                           f"there cannot move the CoM, {mm:.1f} mm from F_r")
    a = total_kg * offset
    m = -float(a @ d) / float(d @ d)
    if m < -_LEVER_EPS_M:
        return CounterMass(None, "cannot_balance", off,
                           f"the mass would have to be negative ({m:.2f} kg per leg): the CoM lies beyond F_r "
                           "towards the leg ends")
    m = max(m, 0.0)
    residual = float(np.linalg.norm(a + m * d)) / (total_kg + 2 * m)
    if residual > tolerance_m:
        return CounterMass(None, "cannot_balance", off,
                           f"{m:.2f} kg per leg would leave the CoM {residual * 1e3:.1f} mm from F_r, beyond "
                           f"{tol_mm:g} mm: the offset is not along q1 + q2 - 2c")
    return CounterMass(m, "needs_mass", residual,
                       f"{m:.2f} kg on each leg end puts the CoM {residual * 1e3:.1f} mm from F_r")


def counter_mass_per_leg(desc: RobotDescription, phi1: float, phi2: float, *, lift_rad: float = 0.0,
                         payload_kg: float = 0.0) -> CounterMass:
    """Equal mass on each leg end that brings the CoM to F_r (paper: Mass Balance), with its status."""
    props = mass_properties(desc, phi1, phi2, lift_rad=lift_rad, payload_kg=payload_kg)
    wheels = wheel_positions(KinematicParams.from_description(desc), phi1, phi2)
    return solve_counter_mass(props.total_kg, props.com[:2], counter_mass_mounts(desc, phi1, phi2),
                              wheels.mean(axis=0), wheels_in_line=len(convex_hull(wheels)) < 3)


def support_polygon(desc: RobotDescription, phi1: float, phi2: float) -> np.ndarray:
    """The convex hull of the four wheel contact points (below the wheel centres), CCW, in F_b."""
    return convex_hull(wheel_positions(KinematicParams.from_description(desc), phi1, phi2))


def signed_margin(point: np.ndarray, polygon: np.ndarray) -> float:
    """Distance from point to the polygon's boundary: positive inside, negative outside.

    A degenerate polygon (the wheels in a line) has no inside; the margin is then minus the
    distance to it, and zero on it.
    """
    point = np.asarray(point, dtype=float)
    n = len(polygon)
    dist = math.inf
    inside = n >= 3
    for i in range(max(n, 1)):
        a, b = polygon[i], polygon[(i + 1) % n]
        ab = b - a
        t = 0.0 if not ab.any() else float(np.clip((point - a) @ ab / (ab @ ab), 0.0, 1.0))
        dist = min(dist, float(np.linalg.norm(point - (a + t * ab))))
        if n >= 3 and ab[0] * (point[1] - a[1]) - ab[1] * (point[0] - a[0]) < 0:
            inside = False
    return dist if inside else -dist


@dataclass(frozen=True, slots=True)
class Balance:
    com_xy: np.ndarray  # the CoM's plan projection, what the support margin is measured from
    geometric_centre_xy: np.ndarray
    support: np.ndarray
    support_margin: float
    com: np.ndarray  # (3,) the CoM in F_b


def balance(desc: RobotDescription, phi1: float, phi2: float, *, lift_rad: float = 0.0, payload_kg: float = 0.0,
            counter_mass_kg: float = 0.0) -> Balance:
    """CoM, F_r, support polygon and the CoM's (plan) margin to its edge, all in F_b."""
    props = mass_properties(desc, phi1, phi2, lift_rad=lift_rad, payload_kg=payload_kg,
                            counter_mass_kg=counter_mass_kg)
    com_xy = props.com[:2]
    poly = support_polygon(desc, phi1, phi2)
    kp = KinematicParams.from_description(desc)
    return Balance(com_xy, wheel_positions(kp, phi1, phi2).mean(axis=0), poly, signed_margin(com_xy, poly), props.com)
