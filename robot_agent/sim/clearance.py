"""The simulated robot's 3D clearance: its solid parts against the world's solids, slice by slice.

Frames and units: the pose x = [p_x, p_y, theta, phi_1, phi_2] is in odom (F_I, SPEC 1), heights
are above the floor (z = 0), metres and radians; the arm lift is the lever's elevation (rad).

The robot as solids (SPEC 1; the paper's tubular body and legs; robot_agent.description):

- each wheel: a cylinder of radius ``wheel_radius`` and width ``wheel_width``, coaxial with its leg
  at axle height (the wheel centre, ``wheel_radius`` above the floor);
- the body tube (joint to joint) and each leg tube (joint to outer wheel centre): round tubes of
  diameter ``max(tube_width, tube_height)`` on the axle line;
- the sensor head (pan unit and top LiDAR) at the arm's current lift: a vertical cylinder about the
  pan axis of radius ``arm.head_radius``, from the lever tip up ``arm.head_height`` (it holds the
  head at any pan angle). Lowered, its top is the robot's overall height (Table I: 0.13 m).

Each part is cut at the heights :func:`slice_heights` (every ``SLICE_SPACING_M`` from
``STEP_HEIGHT_M`` to the top of the head with the arm fully raised): a wheel's section at height z
is a rectangle ``wheel_width`` long along its axle and ``2 sqrt(r_w^2 - (z - r_w)^2)`` along its
drive direction, a tube's a rectangle of the tube's length and its chord at z, the head's a
polygon round its circle. Those sections are checked against the world's sections at the same
heights (World.slices: all slices in one STRtree query, a fraction of a millisecond), so the round
150 mm port is met as it is: the wheels' circles against the port's circle near the floor, the
lowered head against the narrowing top of the port, a raised head against the wall above it.

Below ``STEP_HEIGHT_M`` nothing is checked: a wheel rolls over what is lower (a cable, the lip
left by the port's polygon at the floor), and a wheel resting in the round port touches it at the
bottom, as it touches the floor. The parts' own overlaps (a leg through the body) are not contacts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from robot_agent.description import RobotDescription
from robot_agent.model.kinematics import LEG_OF_WHEEL, KinematicParams, leg_direction, wheel_positions
from robot_agent.sim.world import SliceTree, World

# The lowest height checked: what is lower, a wheel rolls over (m).
STEP_HEIGHT_M = 0.005
# Heights between slices (m): the vertical resolution of the check.
SLICE_SPACING_M = 0.005
# The head's circle as a polygon of this many sides, drawn round the circle (never inside it).
HEAD_SIDES = 16

PARTS = ("wheel_1", "wheel_2", "wheel_3", "wheel_4", "body", "leg_1", "leg_2", "head")


def head_top_at(desc: RobotDescription, arm_lift: float) -> float:
    """Height of the top of the sensor head above the floor (m) at this arm lift (rad)."""
    a = desc.arm
    return desc.geometry.wheel_radius + a.pivot[2] + a.lever_length * math.sin(arm_lift) + a.head_height


def overall_height(desc: RobotDescription, arm_lift: float = 0.0) -> float:
    """The robot's height above the floor (m): the head's top or the wheels' top, whichever is higher."""
    return max(head_top_at(desc, arm_lift), 2 * desc.geometry.wheel_radius)


def slice_heights(desc: RobotDescription) -> tuple[float, ...]:
    """The heights (m) at which the robot is checked: from STEP_HEIGHT_M to the highest the head goes."""
    lift = desc.limits.arm_lift_deg
    top = max(overall_height(desc, math.radians(v)) for v in (lift.lo, lift.hi, min(max(90.0, lift.lo), lift.hi)))
    n = int(math.floor((top - STEP_HEIGHT_M) / SLICE_SPACING_M + 1e-9)) + 1
    return tuple(round(STEP_HEIGHT_M + SLICE_SPACING_M * k, 9) for k in range(n))


def _half_chord(radius: float, centre_z: float, z: np.ndarray) -> np.ndarray:
    """Half the chord of a horizontal circle's section (radius about centre_z) at heights z; 0 outside."""
    return np.sqrt(np.clip(radius**2 - (z - centre_z) ** 2, 0.0, None))


@dataclass(frozen=True, slots=True)
class Contact:
    part: str  # one of PARTS
    solid: str
    height: float  # m, the slice where they meet


class RobotClearance:
    """Collision of the robot's solid parts with the world's solids, in horizontal slices."""

    def __init__(self, desc: RobotDescription, world: World) -> None:
        g = desc.geometry
        self.desc = desc
        self.kp = KinematicParams.from_description(desc)
        self.slices: SliceTree = world.slices(slice_heights(desc))
        z = np.array(self.slices.heights)
        self.z = z
        self.wheel_half = _half_chord(g.wheel_radius, g.wheel_radius, z)  # along the drive direction
        self.tube_half = _half_chord(max(g.tube_width, g.tube_height) / 2, g.wheel_radius, z)
        # Which part (PARTS index) is cut at which slice, and its half extents there (m).
        kw, kt = np.flatnonzero(self.wheel_half > 0), np.flatnonzero(self.tube_half > 0)
        self._rect_part = np.concatenate([np.repeat(np.arange(4), len(kw)), np.repeat(np.arange(4, 7), len(kt))])
        self._rect_k = np.concatenate([np.tile(kw, 4), np.tile(kt, 3)])
        self._rect_along = np.concatenate([np.tile(self.wheel_half[kw], 4),
                                           np.repeat([g.l1, g.l3 / 2, g.l3 / 2], len(kt))])[:, None]
        self._rect_across = np.concatenate([np.full(4 * len(kw), g.wheel_width / 2),
                                            np.tile(self.tube_half[kt], 3)])[:, None]
        self._rect_shift = np.column_stack([self.slices.shifted(self._rect_k), np.zeros(len(self._rect_k))])
        self._joints = np.array([[-g.l1, 0.0], [g.l1, 0.0]])
        step = math.pi / HEAD_SIDES
        ang = 2 * step * np.arange(HEAD_SIDES)
        self._head_ring = desc.arm.head_radius / math.cos(step) * np.column_stack([np.cos(ang), np.sin(ang)])

    # ------------------------------------------------------------------------------- the parts

    def _rects(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Corners (n, 4, 2) in odom, slice index (n,) and part index (n,) of the wheels' and the
        tubes' sections at pose x."""
        g = self.desc.geometry
        px, py, theta, phi1, phi2 = (float(v) for v in x)
        phi = np.array([(phi1, phi2)[leg] for leg in LEG_OF_WHEEL])
        u = np.array([leg_direction(phi1), leg_direction(phi2)])
        # parts 0-3 the wheels (centre, drive direction), 4 the body, 5 and 6 the leg tubes
        centre = np.vstack([wheel_positions(self.kp, phi1, phi2), [0.0, 0.0], self._joints + u * g.l3 / 2])
        along = np.vstack([np.column_stack([np.cos(phi), np.sin(phi)]), [1.0, 0.0], u])
        d = along[self._rect_part]
        a = self._rect_along * d
        c = self._rect_across * np.column_stack([-d[:, 1], d[:, 0]])
        cen = centre[self._rect_part]
        corners = np.stack([cen - a - c, cen + a - c, cen + a + c, cen - a + c], axis=1)
        cs, sn = math.cos(theta), math.sin(theta)
        return corners @ np.array([[cs, sn], [-sn, cs]]) + (px, py), self._rect_k, self._rect_part

    def _head(self, x: np.ndarray, arm_lift: float) -> tuple[np.ndarray, np.ndarray]:
        """Corners (n, HEAD_SIDES, 2) in odom and slice index (n,) of the head's sections."""
        a, g = self.desc.arm, self.desc.geometry
        tip = np.array(a.pivot) + a.lever_length * np.array([math.cos(arm_lift), 0.0, math.sin(arm_lift)])
        bottom = g.wheel_radius + tip[2]
        k = np.flatnonzero((self.z >= bottom) & (self.z <= bottom + a.head_height))
        c, s = math.cos(float(x[2])), math.sin(float(x[2]))
        centre = np.array([x[0] + c * tip[0] - s * tip[1], x[1] + s * tip[0] + c * tip[1]])
        return np.broadcast_to(self._head_ring + centre, (len(k), HEAD_SIDES, 2)), k

    def sections(self, x: np.ndarray, arm_lift: float, shift: bool = False) -> tuple[np.ndarray, np.ndarray,
                                                                                      np.ndarray]:
        """Every section of every part at pose x and this arm lift: shapely polygons in odom (n,),
        their slice index (n,) and part index into PARTS (n,). ``shift``: placed in their slice of
        the world's side-by-side sections (World.slices)."""
        rects, k_rect, part = self._rects(np.asarray(x, dtype=float))
        head, k_head = self._head(x, arm_lift)
        if shift:
            rects = rects + self._rect_shift[:, None, :]
            head = head + np.column_stack([self.slices.shifted(k_head), np.zeros(len(k_head))])[:, None, :]
        polys = shapely.polygons(rects)
        if len(head):
            polys = np.concatenate([polys, shapely.polygons(head)])
        return polys, np.concatenate([k_rect, k_head]), np.concatenate([part, np.full(len(k_head), len(PARTS) - 1)])

    # ------------------------------------------------------------------------------- the checks

    def contacts(self, x: np.ndarray, arm_lift: float) -> list[Contact]:
        """Every (part, solid, height) in contact at pose x and this arm lift."""
        polys, k, part = self.sections(x, arm_lift, shift=True)
        shape, solid = self.slices.hits(polys)
        return [Contact(PARTS[part[i]], str(name), float(self.z[k[i]])) for i, name in zip(shape, solid, strict=True)]

    def collides(self, x: np.ndarray, arm_lift: float) -> list[str]:
        """The names of the solids any part touches at pose x and this arm lift, sorted."""
        polys, _, _ = self.sections(x, arm_lift, shift=True)
        return sorted(set(self.slices.hits(polys)[1].tolist()))
