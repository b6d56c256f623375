"""The pose messages' CDR readers (groundstation/mapping/cdr_decode.py) read what rosbags reads."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.mapping.cdr_decode import (
    JOINT_STATE,
    ODOMETRY,
    decode_gamma_counts,
    decode_joint_state,
    decode_odometry,
)
from groundstation.mapping.poses import JOINT_FIELDS, PoseBuffer, sensor_poses
from robot_agent.wire import messages as m
from robot_agent.wire.messages import WireError


def cdr(msg, msgtype: str, little_endian: bool) -> bytes:
    return bytes(m.typestore().serialize_cdr(msg, msgtype, little_endian=little_endian))


def rosbags_odometry(data: bytes):
    msg = m.decode(data, ODOMETRY)
    return (m.header_stamp_s(msg), *m.odometry_to_pose2d(msg))


def rosbags_gamma(data: bytes):
    return reading_fields(m.read_gamma_counts(m.decode(data, m.GAMMA_COUNTS)))


def reading_fields(r):
    return (r.stamp, r.counts, r.live_time_s, r.interval_s, tuple(r.position), tuple(r.boresight))


def fast_gamma(data: bytes):
    return reading_fields(decode_gamma_counts(data))


def rosbags_joints(data: bytes):
    msg = m.decode(data, JOINT_STATE)
    return m.header_stamp_s(msg), m.joint_positions(msg)


def agree_or_both_refuse(fast, slow, data: bytes) -> None:
    try:
        want = slow(data)
    except WireError:
        with pytest.raises(WireError) as err:
            fast(data)
        assert "\n" not in str(err.value) and str(err.value).startswith(("nav_msgs", "sensor_msgs", "mirrax_msgs"))
        return
    assert fast(data) == want


ODOMS = [m.odometry(1234.5678, 1.25, -3.5, theta, 0.1, 0.0, 0.2, frame_id=f, child_frame_id=c)
         for theta, f, c in ((0.3, "odom", "base_link"), (-3.1, "", "b"), (math.pi, "odo", "base_lin"))]
JOINTS = [m.joint_state(["wheel_1", "leg_1", "leg_2", "arm_lift", "pan", "tilt"], [0.5, 0.1, -0.2, 0.3, 1.5, -0.4],
                        [0.0] * 6, stamp_s=77.125),
          m.joint_state(["pan"], [2.0], stamp_s=1.5, frame_id="abc"),
          m.joint_state(["pan", "tilt"], stamp_s=2.0),  # no positions: {}
          m.joint_state([], stamp_s=3.0, frame_id="x")]


@pytest.mark.parametrize("little_endian", [True, False])
def test_odometry_both_byte_orders_and_every_cut(little_endian):
    for msg in ODOMS:
        data = cdr(msg, ODOMETRY, little_endian)
        assert decode_odometry(data) == rosbags_odometry(data)
        for cut in range(len(data)):  # truncated anywhere: both refuse, or (padding) both read it
            agree_or_both_refuse(decode_odometry, rosbags_odometry, data[:cut])
        for extra in (b"\0" * 3, b"\0" * 4, b"\0" * 9):  # rosbags takes padding to 4 bytes only
            agree_or_both_refuse(decode_odometry, rosbags_odometry, data + extra)


@pytest.mark.parametrize("little_endian", [True, False])
def test_joint_state_both_byte_orders_and_every_cut(little_endian):
    for msg in JOINTS:
        data = cdr(msg, JOINT_STATE, little_endian)
        assert decode_joint_state(data) == rosbags_joints(data)
        for cut in range(len(data)):
            agree_or_both_refuse(decode_joint_state, rosbags_joints, data[:cut])
        agree_or_both_refuse(decode_joint_state, rosbags_joints, data + b"\0" * 8)


DETECTOR_POSE = m.pose(1.0, -2.0, 0.3, orientation=m.quaternion_from_rpy(0.1, -0.4, 2.0))
GAMMAS = [m.gamma_counts(12.5, 17, 0.1, 0.0998, 170.3, DETECTOR_POSE, 30.0, frame_id=f) for f in ("odom", "", "map")]


@pytest.mark.parametrize("little_endian", [True, False])
def test_gamma_counts_both_byte_orders_and_every_cut(little_endian):
    for msg in GAMMAS:
        data = cdr(msg, m.GAMMA_COUNTS, little_endian)
        assert fast_gamma(data) == rosbags_gamma(data)
        assert fast_gamma(data)[1] == 17 and fast_gamma(data)[4] == (1.0, -2.0, 0.3)
        for cut in range(len(data)):
            agree_or_both_refuse(fast_gamma, rosbags_gamma, data[:cut])
        for extra in (b"\0" * 3, b"\0" * 4):
            agree_or_both_refuse(fast_gamma, rosbags_gamma, data + extra)


def test_joint_state_damage_is_one_line():
    data = bytearray(cdr(JOINTS[0], JOINT_STATE, True))
    for bad in (b"\1\0", b"\0\2"):  # not plain CDR
        with pytest.raises(WireError, match="^sensor_msgs/msg/JointState: not a plain CDR payload$"):
            decode_joint_state(bytes(bad) + bytes(data[2:]))
    # a name's length past the end, a name without its NUL, a frame_id without its NUL, not UTF-8
    for offset, byte in ((4 + 20, 0xFF), (4 + 31, ord("x")), (4 + 12, 0xFF), (4 + 24, 0xFF)):
        damaged = bytearray(data)
        damaged[offset] = byte
        with pytest.raises(WireError):
            rosbags_joints(bytes(damaged))
        agree_or_both_refuse(decode_joint_state, rosbags_joints, bytes(damaged))
    positions_for_fewer_names = m.joint_state(["pan"], [2.0])
    positions_for_fewer_names.position = np.array([1.0, 2.0])
    with pytest.raises(WireError, match="2 positions for 1 names"):
        decode_joint_state(cdr(positions_for_fewer_names, JOINT_STATE, True))
    # the cached names of the last message are not taken for other names at the same offset
    a, b = (m.joint_state([n], [1.0]) for n in ("pan", "tip"))
    assert decode_joint_state(cdr(a, JOINT_STATE, True))[1] == {"pan": 1.0}
    assert decode_joint_state(cdr(b, JOINT_STATE, True))[1] == {"tip": 1.0}


def test_sensor_poses_are_sensor_at_bit_for_bit(desc):
    """The batched frames (the export places many scans at once) equal the one-at-a-time ones."""
    rng = np.random.default_rng(3)
    buf = PoseBuffer(desc, horizon_s=1e6)
    for i in range(300):
        buf.add_odom(0.02 * i, *rng.normal(size=2) * 5.0, rng.uniform(-math.pi, math.pi))
        buf.add_joints(0.02 * i + 0.007, dict(zip(JOINT_FIELDS, rng.uniform(-3.0, 3.0, 5))))
    stamps = rng.uniform(0.0, 6.0, 500)
    states = [buf.state_at(s) for s in stamps]
    assert all(s is not None for s in states)
    for frame in ("base_link", "lidar_front", "lidar_top", "pan_tilt", "gamma"):
        many = sensor_poses(desc, frame, [p for p, _ in states], [j for _, j in states])
        one = np.array([buf.sensor_at(frame, s) for s in stamps])
        assert many.shape == (500, 4, 4) and np.array_equal(many, one), frame
    assert buf.state_at(100.0) is None and buf.sensor_at("lidar_top", 100.0) is None
    assert sensor_poses(desc, "lidar_top", [], []).shape == (0, 4, 4)
    with pytest.raises(ValueError, match="unknown frame"):
        sensor_poses(desc, "wheel", [(0.0, 0.0, 0.0)], [(0.0,) * 5])
