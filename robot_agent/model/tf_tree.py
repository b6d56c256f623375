"""The URDF's kinematic tree and its transforms, as robot_state_publisher computes them.

One table of joints (parent link -> child link, origin, axis, mimic rule), derived from the robot
description: robot_agent/model/urdf.py writes it into the URDF, and the agent publishes its
transforms, the moving joints' on ``tf`` with every joint state and the fixed joints' on the
latched ``tf_static`` (SPEC 7), so a viewer that follows ROS conventions places every link.

A joint's transform is its child link's frame in its parent link's frame: the origin (xyz, then
roll-pitch-yaw about fixed x, y, z), then the joint's motion (a rotation about its axis by the
position; a mimic joint at multiplier * position + offset of the joint it follows). The chain of
them reproduces robot_agent.model.frames (tests/test_tf_tree.py checks it, and checks it against
an independent forward kinematics of the generated URDF).

Pure: the description or the URDF text in, matrices out.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.frames import quaternion_xyzw, rot_x, rot_y, rot_z, transform
from robot_agent.model.kinematics import LEG_OF_WHEEL

JointKind = Literal["fixed", "revolute", "continuous"]
Vector = tuple[float, float, float]
ROOT_LINK = "base_link"
ODOM_FRAME = "odom"
MAP_FRAME = "map"  # map -> odom: the localization's correction (REP 105)
TRUTH_FRAME = "base_link_truth"  # map -> base_link_truth: the simulator's true pose (simulation only)


@dataclass(frozen=True, slots=True)
class Mimic:
    """A joint that follows another: position = multiplier * position of ``joint`` + offset."""

    joint: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True, slots=True)
class TreeJoint:
    """One URDF joint: where ``child`` sits on ``parent`` and how it moves."""

    name: str
    kind: JointKind
    parent: str
    child: str
    xyz: Vector = (0.0, 0.0, 0.0)
    rpy: Vector = (0.0, 0.0, 0.0)
    axis: Vector | None = None  # moving joints only
    mimic: Mimic | None = None

    @property
    def moving(self) -> bool:
        return self.kind != "fixed"

    def origin(self) -> np.ndarray:
        """parent -> child at position 0 (URDF <origin>)."""
        r, p, y = self.rpy
        if r == p == y == 0.0:  # most joints: spare the telemetry three matrix products
            return transform(None, self.xyz)
        return transform(rot_z(y) @ rot_y(p) @ rot_x(r), self.xyz)

    def at(self, position: float) -> np.ndarray:
        """parent -> child at ``position`` (rad); a fixed joint ignores it."""
        if self.axis is None or not self.moving:
            return self.origin()
        return self.origin() @ transform(axis_rotation(self.axis, position))


@dataclass(frozen=True, slots=True, eq=False)
class LinkTransform:
    """The child link's frame in the parent link's frame (4x4), the payload of one TransformStamped."""

    joint: str
    parent: str
    child: str
    matrix: np.ndarray

    @property
    def translation(self) -> Vector:
        x, y, z = (float(v) for v in self.matrix[:3, 3])
        return (x, y, z)

    @property
    def rotation_xyzw(self) -> tuple[float, float, float, float]:
        x, y, z, w = (float(v) for v in quaternion_xyzw(self.matrix[:3, :3]))
        return (x, y, z, w)


def axis_rotation(axis: Sequence[float], angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues' formula)."""
    n = math.sqrt(sum(v * v for v in axis))
    x, y, z = (float(v) / n for v in axis)
    s, c = math.sin(angle), math.cos(angle)
    t = 1.0 - c
    return np.array([[c + t * x * x, t * x * y - s * z, t * x * z + s * y],
                     [t * x * y + s * z, c + t * y * y, t * y * z - s * x],
                     [t * x * z - s * y, t * y * z + s * x, c + t * z * z]])


def joint_tree(desc: RobotDescription) -> tuple[TreeJoint, ...]:
    """Every joint of the URDF of ``desc``, parents before children (frames.py's geometry)."""
    g, arm = desc.geometry, desc.arm
    up: Vector = (0.0, 0.0, 1.0)
    lever_axis: Vector = (0.0, -1.0, 0.0)  # + raises the lever from +x towards +z; + tilt looks up
    joints = [
        TreeJoint(f"leg_{leg}", "revolute", ROOT_LINK, f"leg_{leg}_link", (-g.l1 if leg == 1 else g.l1, 0.0, 0.0),
                  axis=up)
        for leg in (1, 2)
    ]
    # A wheel is coaxial with its leg (the leg frame's +y).
    joints += [
        TreeJoint(f"wheel_{i + 1}", "continuous", f"leg_{LEG_OF_WHEEL[i] + 1}_link", f"wheel_{i + 1}_link",
                  (0.0, offset, 0.0), axis=(0.0, 1.0, 0.0))
        for i, offset in enumerate(g.wheel_offsets)
    ]
    front = desc.sensors.lidar_front.offset
    reach = g.l3 + g.counter_mass_offset  # the front leg's end
    gx, gy, gz = desc.sensors.gamma.offset
    px, py, pz = arm.pivot
    joints += [
        TreeJoint("lidar_front_mount", "fixed", "leg_2_link", "lidar_front", (front[0], reach + front[1], front[2])),
        TreeJoint("arm_lift", "revolute", ROOT_LINK, "arm_lever", (px, py, pz), axis=lever_axis),
        # The parallel linkage keeps the pan axis vertical: the level joint undoes the lift.
        TreeJoint("arm_level", "revolute", "arm_lever", "pan_base", (arm.lever_length, 0.0, 0.0), axis=lever_axis,
                  mimic=Mimic("arm_lift", -1.0)),
        TreeJoint("pan", "revolute", "pan_base", "pan_link", axis=up),
        TreeJoint("tilt", "revolute", "pan_link", "pan_tilt", (0.0, 0.0, arm.pan_to_tilt), axis=lever_axis),
        # The top LiDAR's scan plane (x-y) is rolled vertical, containing the pan direction.
        TreeJoint("lidar_top_mount", "fixed", "pan_tilt", "lidar_top", (0.0, 0.0, arm.tilt_to_sensor),
                  (math.pi / 2, 0.0, 0.0)),
        TreeJoint("gamma_mount", "fixed", "pan_tilt", "gamma", (gx, gy, gz)),
    ]
    return tuple(joints)


def joint_tree_from_urdf(urdf: str) -> tuple[TreeJoint, ...]:
    """The joints of a URDF's text (for a reader that has the URDF and not the description).
    ValueError if it is not a URDF or a joint is of a kind this tree has no transform for."""
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as exc:
        raise ValueError(f"robot_description is not XML: {exc}") from None
    if root.tag != "robot":
        raise ValueError(f"robot_description is not a URDF (root element <{root.tag}>)")

    def vector(el: ET.Element | None, attr: str, default: str) -> Vector:
        x, y, z = (float(v) for v in (el.get(attr, default) if el is not None else default).split())
        return (x, y, z)

    joints = []
    for j in root.findall("joint"):
        name, kind = j.get("name", ""), j.get("type", "")
        if kind not in ("fixed", "revolute", "continuous"):
            raise ValueError(f"joint {name!r}: type {kind!r} is not fixed, revolute or continuous")
        parent, child, mimic = j.find("parent"), j.find("child"), j.find("mimic")
        if parent is None or child is None:
            raise ValueError(f"joint {name!r} has no parent or child link")
        origin = j.find("origin")
        axis = vector(j.find("axis"), "xyz", "1 0 0") if kind != "fixed" else None  # URDF's default axis
        if axis is not None and not any(axis):
            raise ValueError(f"joint {name!r} has a zero axis")
        joints.append(TreeJoint(
            name, kind, parent.get("link", ""), child.get("link", ""),
            vector(origin, "xyz", "0 0 0"), vector(origin, "rpy", "0 0 0"), axis,
            Mimic(mimic.get("joint", ""), float(mimic.get("multiplier", "1")), float(mimic.get("offset", "0")))
            if mimic is not None else None,
        ))
    return tuple(joints)


def moving_transforms(tree: Iterable[TreeJoint], positions: Mapping[str, float]) -> list[LinkTransform]:
    """The transform of every moving joint at ``positions`` (joint name -> rad, as joint_states):
    robot_state_publisher's ``tf``. A mimic joint follows its rule; ValueError names the joints
    that ``positions`` lacks."""
    moving = [j for j in tree if j.moving]
    missing = sorted({j.mimic.joint if j.mimic else j.name for j in moving} - set(positions))
    if missing:
        raise ValueError(f"no position for joint(s) {', '.join(missing)}")
    out = []
    for j in moving:
        q = j.mimic.multiplier * positions[j.mimic.joint] + j.mimic.offset if j.mimic else positions[j.name]
        out.append(LinkTransform(j.name, j.parent, j.child, j.at(q)))
    return out


def fixed_transforms(tree: Iterable[TreeJoint]) -> list[LinkTransform]:
    """The transform of every fixed joint: robot_state_publisher's ``tf_static``."""
    return [LinkTransform(j.name, j.parent, j.child, j.origin()) for j in tree if not j.moving]
