"""The map's fields of nav_msgs/Odometry, sensor_msgs/JointState and mirrax_msgs/GammaCounts, read
straight from their CDR.

Replaying a mission, rosbags' general deserializer costs more per pose message than the map does
with it (it builds every nested object, covariances included); these read only what
:meth:`~groundstation.mapping.mission_map.MissionMap.add_message` takes of them, exactly as it
takes it (held against rosbags on recorded messages, both byte orders, in
tests/test_cdr_decode.py). A payload rosbags would refuse (truncated, bad string, a count that
does not fit, more than 3 bytes left over) raises :class:`~robot_agent.wire.messages.WireError`.

Layout (plain CDR, XCDR1, as rosbags reads it): a 4-byte encapsulation header (0, 0 big endian
or 0, 1 little endian, then 2 option bytes), then the fields, each aligned to its size from the
end of the header (strings and sequence counts to 4), an empty sequence not aligned past its count.
"""

from __future__ import annotations

import math
import struct
from functools import lru_cache

import numpy as np

from robot_agent.model.detector import GammaReading
from robot_agent.model.frames import rotation_from_quaternion
from robot_agent.wire.messages import GAMMA_COUNTS, WireError

ODOMETRY = "nav_msgs/msg/Odometry"
JOINT_STATE = "sensor_msgs/msg/JointState"
# after the 8-aligned pose: position 3 + orientation 4 + covariance 36, twist 3 + 3 + 36 (float64)
_ODOM_TAIL = 8 * (3 + 4 + 36 + 3 + 3 + 36)

_S = {  # (stamp + length, uint32, 7 float64s of the pose) per byte order
    1: (struct.Struct("<iII"), struct.Struct("<I"), struct.Struct("<7d")),
    0: (struct.Struct(">iII"), struct.Struct(">I"), struct.Struct(">7d")),
}
# GammaCounts after its header: counts (uint32), then 8-aligned interval, live time, rate, the
# detector's pose (3 + 4) and the collimator's FWHM (float64)
_GAMMA = {1: struct.Struct("<11d"), 0: struct.Struct(">11d")}


def _body(data: bytes | bytearray | memoryview, msgtype: str) -> tuple[memoryview, int]:
    buf = memoryview(data).cast("B")
    if len(buf) < 4 or buf[0] != 0 or buf[1] not in (0, 1):
        raise WireError(f"{msgtype}: not a plain CDR payload")
    return buf[4:], buf[1]


def _string_end(body: memoryview, pos: int, n: int, msgtype: str) -> int:
    """The end of a string of length field ``n`` (its bytes and the NUL) at ``pos``, checked."""
    end = pos + 4 + n
    if n < 1 or end > len(body) or body[end - 1] != 0:
        raise WireError(f"{msgtype}: bad string at offset {pos}")
    return end


def _check_end(body: memoryview, pos: int, msgtype: str) -> None:
    if pos > len(body):
        raise WireError(f"{msgtype}: payload of {len(body) + 4} bytes is truncated")
    if pos + 3 < len(body):  # rosbags allows padding to 4 bytes only
        raise WireError(f"{msgtype}: {len(body) - pos} bytes after the message")


def decode_odometry(data: bytes | bytearray | memoryview) -> tuple[float, float, float, float]:
    """(header stamp s, x, y, theta) of an Odometry payload, as header_stamp_s and
    odometry_to_pose2d give them from the decoded message."""
    body, little = _body(data, ODOMETRY)
    head, u32, pose = _S[little]
    try:
        sec, nanosec, n = head.unpack_from(body, 0)
        pos = (_string_end(body, 8, n, ODOMETRY) + 3) & ~3
        (n,) = u32.unpack_from(body, pos)  # child_frame_id
        pos = (_string_end(body, pos, n, ODOMETRY) + 7) & ~7
        _check_end(body, pos + _ODOM_TAIL, ODOMETRY)
        x, y, _, qx, qy, qz, qw = pose.unpack_from(body, pos)
    except struct.error as exc:
        raise WireError(f"{ODOMETRY}: malformed CDR payload: {exc}") from None
    # robot_agent.wire.messages.time_to_s and yaw_from_quaternion, term for term
    return (sec + nanosec * 1e-9, x, y, math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))


def decode_joint_state(data: bytes | bytearray | memoryview) -> tuple[float, dict[str, float]]:
    """(header stamp s, {name: position}) of a JointState payload, as header_stamp_s and
    joint_positions give them (empty without positions; positions not matching the names raise)."""
    global _last_names
    body, little = _body(data, JOINT_STATE)
    head, u32, _ = _S[little]
    try:
        sec, nanosec, n = head.unpack_from(body, 0)
        start = (_string_end(body, 8, n, JOINT_STATE) + 3) & ~3
        cached = _last_names
        if cached[0] == start and body[start : cached[1]] == cached[2]:
            names, pos = cached[3], cached[1]  # the same names as the last message: most of the cost
        else:
            names, pos = _names(body, start, u32)
            _last_names = (start, pos, bytes(body[start:pos]), names)
        positions: tuple[float, ...] = ()
        for k in range(3):  # position, velocity, effort: float64 sequences; the map takes positions
            pos = (pos + 3) & ~3
            (count,) = u32.unpack_from(body, pos)
            pos += 4
            if count:
                if pos + 8 * count > len(body):  # rosbags' check, before the alignment
                    raise WireError(f"{JOINT_STATE}: {count} values do not fit")
                pos = (pos + 7) & ~7
                if pos + 8 * count > len(body):
                    raise WireError(f"{JOINT_STATE}: {count} values do not fit")
            if k == 0:
                positions = _doubles(little, count).unpack_from(body, pos)
            pos += 8 * count
        _check_end(body, pos, JOINT_STATE)
    except (struct.error, UnicodeDecodeError) as exc:
        raise WireError(f"{JOINT_STATE}: malformed CDR payload: {exc}") from None
    if positions and len(positions) != len(names):
        raise WireError(f"{JOINT_STATE}: {len(positions)} positions for {len(names)} names")
    return sec + nanosec * 1e-9, dict(zip(names, positions))


# (start, end, bytes, names) of the last names decoded: a robot sends the same names every time
_last_names: tuple[int, int, bytes, tuple[str, ...]] = (-1, -1, b"", ())


def _names(body: memoryview, pos: int, u32: struct.Struct) -> tuple[tuple[str, ...], int]:
    (count,) = u32.unpack_from(body, pos)
    pos += 4
    if pos + 5 * count > len(body):
        raise WireError(f"{JOINT_STATE}: {count} names do not fit")
    names = []
    for _ in range(count):
        pos = (pos + 3) & ~3
        (n,) = u32.unpack_from(body, pos)
        end = _string_end(body, pos, n, JOINT_STATE)
        names.append(bytes(body[pos + 4 : end - 1]).decode())
        pos = end
    return tuple(names), pos


@lru_cache(maxsize=64)
def _doubles(little: int, count: int) -> struct.Struct:
    return struct.Struct(f"{'<' if little else '>'}{count}d")



def decode_gamma_counts(data: bytes | bytearray | memoryview) -> GammaReading:
    """The reading of a GammaCounts payload, as read_gamma_counts gives it from the decoded message."""
    body, little = _body(data, GAMMA_COUNTS)
    head, u32, _ = _S[little]
    try:
        sec, nanosec, n = head.unpack_from(body, 0)
        pos = (_string_end(body, 8, n, GAMMA_COUNTS) + 3) & ~3
        (counts,) = u32.unpack_from(body, pos)
        pos = (pos + 4 + 7) & ~7
        _check_end(body, pos + _GAMMA[little].size, GAMMA_COUNTS)
        interval, live, _, px, py, pz, qx, qy, qz, qw, _ = _GAMMA[little].unpack_from(body, pos)
    except struct.error as exc:
        raise WireError(f"{GAMMA_COUNTS}: malformed CDR payload: {exc}") from None
    r = rotation_from_quaternion(np.array([qx, qy, qz, qw]))
    return GammaReading(sec + nanosec * 1e-9, int(counts), float(live), float(interval),
                        np.array([px, py, pz], dtype=float), r[:, 0].copy())
