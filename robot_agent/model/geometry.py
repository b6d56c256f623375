"""Plan-view geometry and mass properties of a MIRRAX configuration. Pure numpy, no I/O.

The outline is the union of rectangles of SPEC.md section 1 (body, legs, wheels); the footprint
width is the minimum width of its convex hull, which decides whether the robot fits a port or a
corridor. Mass properties follow the paper's Mass Balance section with SPEC.md's placement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.kinematics import LEG_OF_WHEEL, KinematicParams, leg_direction, wheel_positions

# The straight-line configuration, from the frame conventions (SPEC.md section 1): both legs
# along the body axis, leg 1 pointing back and leg 2 forward.
STRAIGHT_LINE = (math.pi / 2, -math.pi / 2)


def in_straight_line(phi1: float, phi2: float, guard: float) -> bool:
    """Both legs within ``guard`` (rad, inclusive) of the straight line (+90, -90) deg."""
    return abs(phi1 - STRAIGHT_LINE[0]) <= guard and abs(phi2 - STRAIGHT_LINE[1]) <= guard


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


@dataclass(frozen=True, slots=True)
class PointMass:
    name: str
    mass: float
    xy: np.ndarray


def point_masses(desc: RobotDescription, phi1: float, phi2: float, payload_kg: float = 0.0) -> list[PointMass]:
    """The robot as point masses in F_b (Table I masses, SPEC.md placement)."""
    m, g = desc.masses, desc.geometry
    if payload_kg < 0:
        raise ValueError(f"payload must be >= 0 kg, got {payload_kg}")
    joints = joint_positions(desc)
    kp = KinematicParams.from_description(desc)
    masses = [PointMass("body_arm", m.body_arm, np.zeros(2))]
    if payload_kg > 0:
        masses.append(PointMass("payload", payload_kg, np.zeros(2)))
    for leg, phi in enumerate((phi1, phi2)):
        masses.append(PointMass(f"joint_{leg + 1}", m.joint, joints[leg]))
        masses.append(PointMass(f"leg_{leg + 1}", m.legs[leg], joints[leg] + leg_direction(phi) * g.l3 / 2))
    for i, p in enumerate(wheel_positions(kp, phi1, phi2)):
        masses.append(PointMass(f"wheel_{i + 1}", m.wheel, p))
    return masses


def centre_of_mass(masses: list[PointMass]) -> np.ndarray:
    total = sum(pm.mass for pm in masses)
    return sum(pm.mass * pm.xy for pm in masses) / total


def counter_mass_mounts(desc: RobotDescription, phi1: float, phi2: float) -> np.ndarray:
    """Counter-mass mount points (the leg ends, l3 + offset from each joint) in F_b (2x2)."""
    g = desc.geometry
    joints = joint_positions(desc)
    reach = g.l3 + g.counter_mass_offset
    return np.array([joints[leg] + leg_direction(phi) * reach for leg, phi in enumerate((phi1, phi2))])


def counter_mass_per_leg(desc: RobotDescription, phi1: float, phi2: float, payload_kg: float = 0.0) -> float:
    """Equal mass m on each leg end that brings the CoM closest to F_r (paper: Mass Balance).

    With S the first moment and M the mass of the robot, q1 + q2 the mounts and c = F_r, the CoM
    (S + m (q1 + q2)) / (M + 2 m) = c is linear in m: m (q1 + q2 - 2c) = c M - S, solved in the
    least-squares sense (exact when the offset lies along q1 + q2 - 2c, as at the U). Where
    q1 + q2 = 2c (the straight line) equal masses cannot move the CoM relative to F_r and the
    minimum-norm answer, 0, is returned; a negative answer (mass needed on the other side) is 0 too.
    """
    masses = point_masses(desc, phi1, phi2, payload_kg)
    total = sum(pm.mass for pm in masses)
    first_moment = sum(pm.mass * pm.xy for pm in masses)
    kp = KinematicParams.from_description(desc)
    c = wheel_positions(kp, phi1, phi2).mean(axis=0)
    q = counter_mass_mounts(desc, phi1, phi2).sum(axis=0)
    lever = q - 2 * c
    denom = float(lever @ lever)
    if denom < 1e-12:
        return 0.0
    return max(0.0, float(lever @ (c * total - first_moment)) / denom)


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
    com_xy: np.ndarray
    geometric_centre_xy: np.ndarray
    support: np.ndarray
    support_margin: float


def balance(desc: RobotDescription, phi1: float, phi2: float, payload_kg: float = 0.0) -> Balance:
    """CoM, F_r, support polygon and the CoM's margin to its edge, all in F_b."""
    com = centre_of_mass(point_masses(desc, phi1, phi2, payload_kg))
    poly = support_polygon(desc, phi1, phi2)
    kp = KinematicParams.from_description(desc)
    return Balance(com, wheel_positions(kp, phi1, phi2).mean(axis=0), poly, signed_margin(com, poly))
