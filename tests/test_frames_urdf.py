"""The generated URDF and the frames module agree, checked with an independent URDF forward kinematics."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot_agent.model import frames
from robot_agent.model.frames import wrap_angle
from robot_agent.model.kinematics import wheel_positions
from robot_agent.model.urdf import build_urdf


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula, written here independently of robot_agent.model.frames."""
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    x, yv, z = np.eye(3)
    return axis_angle(z, y) @ axis_angle(yv, p) @ axis_angle(x, r)


def urdf_fk(urdf: str, q: dict[str, float]) -> dict[str, np.ndarray]:
    """Pose of every link in the root link's frame, per the URDF spec (origin, then joint motion)."""
    root = ET.fromstring(urdf)
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    poses: dict[str, np.ndarray] = {}

    def pose(link: str) -> np.ndarray:
        if link in poses:
            return poses[link]
        j = joints.get(link)
        if j is None:
            poses[link] = np.eye(4)
            return poses[link]
        o = j.find("origin")
        t = np.eye(4)
        t[:3, :3] = rpy_matrix(*[float(v) for v in o.get("rpy").split()])
        t[:3, 3] = [float(v) for v in o.get("xyz").split()]
        value = q.get(j.get("name"), 0.0)
        mimic = j.find("mimic")
        if mimic is not None:
            value = float(mimic.get("multiplier")) * q.get(mimic.get("joint"), 0.0) + float(mimic.get("offset"))
        motion = np.eye(4)
        if j.get("type") in ("revolute", "continuous"):
            motion[:3, :3] = axis_angle(np.array([float(v) for v in j.find("axis").get("xyz").split()]), value)
        poses[link] = pose(j.find("parent").get("link")) @ t @ motion
        return poses[link]

    for link in root.findall("link"):
        pose(link.get("name"))
    return poses


@pytest.mark.parametrize("q", [
    frames.JointPositions(),
    frames.JointPositions(leg_1=1.2, leg_2=-0.4, arm_lift=0.9, pan=0.7, tilt=-0.3),
    frames.JointPositions(leg_1=math.pi / 2, leg_2=-math.pi / 2, arm_lift=0.0, pan=-2.0, tilt=0.5),
])
def test_urdf_matches_frames(desc, kp, q):
    urdf = build_urdf(desc)
    fk = urdf_fk(urdf, {"leg_1": q.leg_1, "leg_2": q.leg_2, "arm_lift": q.arm_lift, "pan": q.pan, "tilt": q.tilt})
    for name, t in frames.sensor_frames_in_base(desc, q).items():
        np.testing.assert_allclose(fk[name], t, atol=1e-9, err_msg=name)
    # wheel links sit where the plan-view kinematics puts the wheels
    p = wheel_positions(kp, q.leg_1, q.leg_2)
    for i in range(4):
        np.testing.assert_allclose(fk[f"wheel_{i + 1}_link"][:2, 3], p[i], atol=1e-9)
        assert fk[f"wheel_{i + 1}_link"][2, 3] == pytest.approx(0.0)


def test_urdf_joints_and_limits(desc):
    root = ET.fromstring(build_urdf(desc))
    movable = {j.get("name"): j for j in root.findall("joint") if j.get("type") != "fixed"}
    assert set(movable) == {
        "wheel_1",
        "wheel_2",
        "wheel_3",
        "wheel_4",
        "leg_1",
        "leg_2",
        "arm_lift",
        "arm_level",
        "pan",
        "tilt",
    }
    lim = movable["leg_1"].find("limit")
    assert float(lim.get("lower")) == desc.limits.leg_1.lo and float(lim.get("upper")) == desc.limits.leg_1.hi
    masses = sum(
        float(link.find("inertial/mass").get("value"))
        for link in root.findall("link")
        if link.find("inertial") is not None
    )
    assert masses == pytest.approx(desc.masses.total)


def test_sensor_conventions(desc):
    g = desc.geometry
    # front LiDAR at the U: at the front leg's end, looking forward (+x)
    t = frames.front_lidar_in_base(desc, 0.0)
    np.testing.assert_allclose(t[:3, 3], [g.l1, g.l3 + g.counter_mass_offset, desc.sensors.lidar_front.offset[2]])
    np.testing.assert_allclose(t[:3, 0], [1, 0, 0], atol=1e-12)
    # top LiDAR: its scan plane (x-y) is vertical and contains the pan direction
    t = frames.top_lidar_in_base(desc, 0.5, math.radians(30), 0.0)
    normal = t[:3, 2]
    assert abs(normal[2]) < 1e-12
    np.testing.assert_allclose(t[:3, 0], [math.cos(math.radians(30)), math.sin(math.radians(30)), 0], atol=1e-12)
    # positive tilt looks up
    assert frames.gamma_in_base(desc, 0, 0, 0.4)[2, 0] == pytest.approx(math.sin(0.4))
    # lifting the lever raises the pan unit by lever_length * sin(lift)
    z0 = frames.pan_tilt_in_base(desc, 0, 0, 0)[2, 3]
    z1 = frames.pan_tilt_in_base(desc, math.pi / 2, 0, 0)[2, 3]
    assert z1 - z0 == pytest.approx(desc.arm.lever_length)


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        r = rpy_matrix(*rng.uniform(-3, 3, 3))
        q = frames.quaternion_xyzw(r)
        assert np.linalg.norm(q) == pytest.approx(1) and q[3] >= 0
        np.testing.assert_allclose(frames.rotation_from_quaternion(q), r, atol=1e-12)


# --- wrap_angle ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("angle", "expected"),
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),  # (-pi, pi]: -pi maps to +pi
        (3 * math.pi, math.pi),
        (2 * math.pi + 0.1, 0.1),
        (-0.1, -0.1),
        (-6.0, 2 * math.pi - 6.0),
    ],
)
def test_wrap_angle_cases(angle, expected):
    assert wrap_angle(angle) == pytest.approx(expected, abs=1e-12)


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range_and_equivalence(angle):
    w = wrap_angle(angle)
    assert -math.pi < w <= math.pi
    turns = (angle - w) / (2 * math.pi)
    assert turns == pytest.approx(round(turns), abs=1e-9)
