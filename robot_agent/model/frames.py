"""Rigid frames of MIRRAX in 3D: links, sensor mounts and the odom -> base_link transform.

Pure numpy, no I/O. The simulated sensors and the readings' poses use these functions; the URDF
and the agent's tf and tf_static (robot_agent/model/tf_tree.py) give the same frames joint by
joint (tests/test_frames_urdf.py, tests/test_tf_tree.py), so the drawing, the simulation and the
published frames agree.

Conventions: base_link is F_b at the body tube's centre, r_w above the floor (the legs and wheel
axles are at wheel-centre height). The arm lever rises from +x (lowered, 0) towards +z; a
parallel linkage keeps the pan axis vertical. The pan-tilt frame looks along its +x. The top
LiDAR's scan frame is the pan-tilt frame rolled by +90 deg about x, so its scan plane (a ROS
LaserScan's x-y plane) is vertical and contains the pan direction; sweeping the pan gives 3D.
The front LiDAR sits at the front leg's end, scanning horizontally, looking along the leg's
drive direction (yaw phi_2: forward at the U).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot_agent.description import RobotDescription


def wrap_angle(angle: float) -> float:
    """The angle in (-pi, pi], so a heading error turns the robot the short way."""
    wrapped = math.remainder(angle, 2.0 * math.pi)  # in [-pi, pi]
    return math.pi if wrapped == -math.pi else wrapped


def beam_angles(n: int, angle_min: float, angle_increment: float) -> np.ndarray:
    """Angle (rad) of each of a planar LiDAR's n beams: a_i = angle_min + i * angle_increment."""
    return angle_min + angle_increment * np.arange(n, dtype=np.float64)


@lru_cache(maxsize=16)
def beam_directions(n: int, angle_min: float, angle_increment: float) -> np.ndarray:
    """(n, 3) unit directions of the beams in the scan frame: beam i along (cos a_i, sin a_i, 0),
    counter-clockwise about +z from +x (sensor_msgs/LaserScan). Cached, so read-only."""
    a = beam_angles(n, angle_min, angle_increment)
    d = np.column_stack((np.cos(a), np.sin(a), np.zeros(n)))
    d.setflags(write=False)
    return d


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def transform(rotation: np.ndarray | None = None, translation: np.ndarray | tuple | None = None) -> np.ndarray:
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = rotation
    if translation is not None:
        t[:3, 3] = translation
    return t


@dataclass(frozen=True, slots=True)
class JointPositions:
    """Every articulated joint of MIRRAX (rad). Wheel angles only matter for drawing."""

    leg_1: float = 0.0
    leg_2: float = 0.0
    arm_lift: float = 0.0
    pan: float = 0.0
    tilt: float = 0.0


def base_in_odom(desc: RobotDescription, px: float, py: float, theta: float) -> np.ndarray:
    """odom -> base_link: the planar pose lifted to wheel-centre height."""
    return transform(rot_z(theta), (px, py, desc.geometry.wheel_radius))


def leg_joint_in_base(desc: RobotDescription, leg: int, phi: float) -> np.ndarray:
    """base_link -> leg_<leg> (leg 1 or 2): at (-/+ l1, 0, 0), yawed by phi; the leg lies along its +y."""
    x = -desc.geometry.l1 if leg == 1 else desc.geometry.l1
    return transform(rot_z(phi), (x, 0.0, 0.0))


def leg_end_in_base(desc: RobotDescription, leg: int, phi: float) -> np.ndarray:
    """The leg's end (counter-mass and front-LiDAR mount), l3 + offset along the leg."""
    g = desc.geometry
    return leg_joint_in_base(desc, leg, phi) @ transform(None, (0.0, g.l3 + g.counter_mass_offset, 0.0))


def front_lidar_in_base(desc: RobotDescription, phi2: float) -> np.ndarray:
    """base_link -> lidar_front: at the front leg's end, looking along the leg's drive direction."""
    off = desc.sensors.lidar_front.offset
    return leg_end_in_base(desc, 2, phi2) @ transform(None, off)


def pan_tilt_in_base(desc: RobotDescription, arm_lift: float, pan: float, tilt: float) -> np.ndarray:
    """base_link -> pan_tilt: lever tip, pan about the vertical, tilt about the pan frame's y (+ looks up)."""
    a = desc.arm
    tip = np.array(a.pivot) + a.lever_length * np.array([math.cos(arm_lift), 0.0, math.sin(arm_lift)])
    return transform(rot_z(pan), tip) @ transform(None, (0.0, 0.0, a.pan_to_tilt)) @ transform(rot_y(-tilt))


def top_lidar_in_base(desc: RobotDescription, arm_lift: float, pan: float, tilt: float) -> np.ndarray:
    """base_link -> lidar_top: above the tilt axis, scan frame rolled vertical."""
    up = transform(None, (0.0, 0.0, desc.arm.tilt_to_sensor))
    return pan_tilt_in_base(desc, arm_lift, pan, tilt) @ up @ transform(rot_x(math.pi / 2))


def gamma_in_base(desc: RobotDescription, arm_lift: float, pan: float, tilt: float) -> np.ndarray:
    """base_link -> gamma: beside the top LiDAR; the collimator's boresight is the frame's +x."""
    return pan_tilt_in_base(desc, arm_lift, pan, tilt) @ transform(None, desc.sensors.gamma.offset)


def sensor_frames_in_base(desc: RobotDescription, j: JointPositions) -> dict[str, np.ndarray]:
    """base_link -> each sensor's frame (on tf and tf_static as the URDF's chain of joints)."""
    return {
        "lidar_front": front_lidar_in_base(desc, j.leg_2),
        "pan_tilt": pan_tilt_in_base(desc, j.arm_lift, j.pan, j.tilt),
        "lidar_top": top_lidar_in_base(desc, j.arm_lift, j.pan, j.tilt),
        "gamma": gamma_in_base(desc, j.arm_lift, j.pan, j.tilt),
    }


def quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method, w >= 0)."""
    m = rotation
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
