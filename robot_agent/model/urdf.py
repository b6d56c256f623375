"""The URDF of MIRRAX, generated from the robot description (served as robot_description).

The joints are robot_agent.model.tf_tree's table (the transforms the agent publishes on tf and
tf_static); the chain reproduces robot_agent.model.frames exactly (tests/test_frames_urdf.py checks
it with an independent URDF forward-kinematics). Joint names are those of joint_states (SPEC 7):
wheel_1..4, leg_1, leg_2, arm_lift, pan, tilt; arm_level is a mimic joint (the parallel linkage
that keeps the pan axis vertical), not a joint the robot reports.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

from robot_agent.description import RobotDescription
from robot_agent.model.tf_tree import TreeJoint, joint_tree

# Colours for the drawing: body and legs anodised grey, wheels black, sensors orange.
_COLOURS = {"frame": (0.62, 0.64, 0.68, 1.0), "wheel": (0.12, 0.12, 0.13, 1.0), "sensor": (0.95, 0.55, 0.1, 1.0)}


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.12g}" for v in values)


class _Builder:
    def __init__(self, name: str) -> None:
        self.root = ET.Element("robot", name=name)
        for colour, rgba in _COLOURS.items():
            ET.SubElement(ET.SubElement(self.root, "material", name=colour), "color", rgba=_fmt(*rgba))

    def link(self, name: str, geometry: ET.Element | None = None, xyz=(0, 0, 0), rpy=(0, 0, 0),
             colour: str = "frame", mass: float | None = None, com=(0, 0, 0)) -> None:
        link = ET.SubElement(self.root, "link", name=name)
        if geometry is not None:
            for tag in ("visual", "collision"):
                el = ET.SubElement(link, tag)
                ET.SubElement(el, "origin", xyz=_fmt(*xyz), rpy=_fmt(*rpy))
                ET.SubElement(el, "geometry").append(geometry)
                if tag == "visual":
                    ET.SubElement(el, "material", name=colour)
        if mass is not None:
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "origin", xyz=_fmt(*com), rpy="0 0 0")
            ET.SubElement(inertial, "mass", value=f"{mass:.6g}")
            # Point-mass model (SPEC.md): a small isotropic inertia keeps URDF tools content.
            i = mass * 1e-4
            ET.SubElement(
                inertial, "inertia", ixx=f"{i:.3g}", iyy=f"{i:.3g}", izz=f"{i:.3g}", ixy="0", ixz="0", iyz="0"
            )

    def joint(self, j: TreeJoint, limit: tuple[float, float, float] | None = None) -> None:
        el = ET.SubElement(self.root, "joint", name=j.name, type=j.kind)
        ET.SubElement(el, "parent", link=j.parent)
        ET.SubElement(el, "child", link=j.child)
        ET.SubElement(el, "origin", xyz=_fmt(*j.xyz), rpy=_fmt(*j.rpy))
        if j.axis is not None:
            ET.SubElement(el, "axis", xyz=_fmt(*j.axis))
        if limit is not None:
            lo, hi, vel = limit
            ET.SubElement(el, "limit", lower=f"{lo:.6g}", upper=f"{hi:.6g}", velocity=f"{vel:.6g}", effort="10")
        elif j.moving:
            ET.SubElement(el, "limit", effort="10", velocity="100")
        if j.mimic is not None:
            ET.SubElement(el, "mimic", joint=j.mimic.joint, multiplier=f"{j.mimic.multiplier:.12g}",
                          offset=f"{j.mimic.offset:.12g}")


def _box(x: float, y: float, z: float) -> ET.Element:
    return ET.Element("box", size=_fmt(x, y, z))


def _cylinder(radius: float, length: float) -> ET.Element:
    return ET.Element("cylinder", radius=f"{radius:.6g}", length=f"{length:.6g}")


def build_urdf(desc: RobotDescription) -> str:
    """The URDF XML text of the robot in ``desc``; its joints are robot_agent.model.tf_tree's."""
    g, m, lim, arm = desc.geometry, desc.masses, desc.limits, desc.arm
    joints = {j.name: j for j in joint_tree(desc)}
    b = _Builder(desc.name.lower())
    b.link("base_link", _box(2 * g.l1, g.tube_width, g.tube_height), mass=m.body_arm)
    for leg in (1, 2):
        rng = lim.legs[leg - 1]
        b.joint(joints[f"leg_{leg}"], limit=(rng.lo, rng.hi, lim.leg_rate))
        b.link(f"leg_{leg}_link", _box(g.tube_width, g.l3, g.tube_height), xyz=(0, g.l3 / 2, 0),
               mass=m.legs[leg - 1] + m.joint, com=(0, g.l3 / 2 * m.legs[leg - 1] / (m.legs[leg - 1] + m.joint), 0))
    for i in range(len(g.wheel_offsets)):
        # The wheel's axle lies along its leg (+y of the leg frame); URDF cylinders run along z.
        b.joint(joints[f"wheel_{i + 1}"])
        b.link(f"wheel_{i + 1}_link", _cylinder(g.wheel_radius, g.wheel_width), rpy=(math.pi / 2, 0, 0),
               colour="wheel", mass=m.wheel)
    b.joint(joints["lidar_front_mount"])
    b.link("lidar_front", _cylinder(0.025, 0.04), colour="sensor")

    lift = lim.arm_lift_deg
    b.joint(joints["arm_lift"],
            limit=(math.radians(lift.lo), math.radians(lift.hi), math.radians(lim.arm_lift_rate_deg)))
    b.link("arm_lever", _box(arm.lever_length, 0.02, 0.02), xyz=(arm.lever_length / 2, 0, 0))
    b.joint(joints["arm_level"],
            limit=(-math.radians(lift.hi), -math.radians(lift.lo), math.radians(lim.arm_lift_rate_deg)))
    b.link("pan_base")
    pan, tilt, rate = lim.pan_deg, lim.tilt_deg, math.radians(lim.pan_tilt_rate_deg)
    b.joint(joints["pan"], limit=(math.radians(pan.lo), math.radians(pan.hi), rate))
    b.link("pan_link", _cylinder(0.02, arm.pan_to_tilt), xyz=(0, 0, arm.pan_to_tilt / 2), colour="sensor")
    b.joint(joints["tilt"], limit=(math.radians(tilt.lo), math.radians(tilt.hi), rate))
    b.link("pan_tilt", _box(0.04, 0.08, 0.02), colour="sensor")
    b.joint(joints["lidar_top_mount"])
    b.link("lidar_top", _box(0.06, 0.06, 0.087), colour="sensor")
    b.joint(joints["gamma_mount"])
    b.link("gamma", _cylinder(0.012, 0.06), rpy=(0, math.pi / 2, 0), colour="sensor")
    ET.indent(b.root)
    return '<?xml version="1.0"?>\n' + ET.tostring(b.root, encoding="unicode") + "\n"
