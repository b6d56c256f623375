"""LaserScan ranges to points in odom.

Beam i points at a_i = angle_min + i * angle_increment about the sensor's +z, counter-clockwise
from +x, i.e. along (cos a_i, sin a_i, 0) in the sensor frame (sensor_msgs/LaserScan and
robot_agent.model.frames.beam_directions). REP 117: +inf (no return / too far) and -inf (too near) and NaN are not
points; only finite ranges are. Optional range_min / range_max also drop finite values outside
[range_min, range_max] (a real sensor's out-of-spec values; the agent never sends any).

The whole scan is placed with one pose (the pose at the scan's stamp): the sensors scan in well
under the pose's rate of change when the robot stops to sweep (stop, sweep, move on).

:func:`decode_laser_scan` reads a LaserScan's CDR payload straight into numpy (the ranges are a
view of the payload): replaying a mission, rosbags' general deserializer cost more per scan
than placing the scan. It reads what rosbags reads (held against it in tests/test_export.py).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from robot_agent.model.frames import beam_directions
from robot_agent.wire.messages import WireError

if TYPE_CHECKING:
    from groundstation.mapping.poses import PoseBuffer


def scan_points(
    ranges: np.ndarray,
    angle_min: float,
    angle_increment: float,
    T_odom_sensor: np.ndarray,  # noqa: N803 - the frame convention's name
    *,
    range_min: float | None = None,
    range_max: float | None = None,
) -> np.ndarray:
    """(N, 3) float64 points in odom of the finite ranges of one scan, in beam order."""
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    t = np.asarray(T_odom_sensor, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"T_odom_sensor must be 4x4, got shape {t.shape}")
    ok = np.isfinite(r)
    if range_min is not None:
        ok &= r >= range_min
    if range_max is not None:
        ok &= r <= range_max
    d = beam_directions(r.size, float(angle_min), float(angle_increment))
    if not ok.all():
        d, r = d[ok], r[ok]
    # p_odom = R p_local + t; the local z is 0, so only R's first two columns matter. Written
    # out rather than as a matmul: BLAS on a (N, 2) @ (2, 3) costs more in threads than in sums.
    x = d[:, 0] * r
    y = d[:, 1] * r
    return x[:, None] * t[:3, 0] + y[:, None] * t[:3, 1] + t[:3, 3]


def place_scans(scans: Sequence[Any], poses: np.ndarray) -> list[np.ndarray]:
    """:func:`scan_points` of many scans, each with its pose (``poses`` (M, 4, 4) T_odom_sensor),
    bit for bit; the scans have ``ranges``, ``angle_min``, ``angle_increment``, ``range_min`` and
    ``range_max`` (floats). The scans of one beam layout are placed as one (M, n) array."""
    out: list[np.ndarray] = [np.zeros((0, 3))] * len(scans)
    groups: dict[tuple[int, float, float], list[int]] = {}
    for i, sc in enumerate(scans):
        groups.setdefault((len(sc.ranges), float(sc.angle_min), float(sc.angle_increment)), []).append(i)
    for (n, angle_min, angle_increment), idx in groups.items():
        r = np.array([scans[i].ranges for i in idx], dtype=np.float64).reshape(len(idx), n)
        ok = np.isfinite(r)
        ok &= r >= np.array([float(scans[i].range_min) for i in idx])[:, None]
        ok &= r <= np.array([float(scans[i].range_max) for i in idx])[:, None]
        d = beam_directions(n, angle_min, angle_increment)
        t = poses[idx]
        with np.errstate(invalid="ignore", over="ignore"):  # the non-finite ranges go, unused
            x = (d[:, 0] * r)[..., None]
            y = (d[:, 1] * r)[..., None]
            # scan_points' sums, in its order, for every beam of every scan
            pts = x * t[:, None, :3, 0] + y * t[:, None, :3, 1] + t[:, None, :3, 3]
        kept = pts[ok]
        for i, part in zip(idx, np.split(kept, np.cumsum(ok.sum(axis=1))[:-1])):
            out[i] = part
    return out


def scan_message_points(msg: Any, poses: PoseBuffer) -> np.ndarray | None:
    """Points in odom of a decoded sensor_msgs/LaserScan, placed with the pose buffer at the scan's
    stamp in its header's frame ("lidar_top" or "lidar_front"); None when the pose is not known
    at that stamp (too old, or ahead of the odometry received so far)."""
    t = poses.sensor_at(msg.header.frame_id, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
    if t is None:
        return None
    return scan_points(msg.ranges, msg.angle_min, msg.angle_increment, t,
                       range_min=msg.range_min, range_max=msg.range_max)


@dataclass(frozen=True, slots=True)
class ScanFields:
    """What the map uses of a sensor_msgs/LaserScan (``ranges`` is read-only float32)."""

    stamp_s: float  # header stamp: sec + nanosec * 1e-9, as robot_agent.wire.messages.time_to_s
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray


_LE = (struct.Struct("<iII"), struct.Struct("<7f"), struct.Struct("<I"))
_BE = (struct.Struct(">iII"), struct.Struct(">7f"), struct.Struct(">I"))


def decode_laser_scan(data: bytes | bytearray | memoryview) -> ScanFields:
    """A LaserScan CDR payload (4-byte encapsulation header, then plain CDR, either byte order).

    Layout, offsets from the end of the header, each field aligned to its size: stamp sec int32,
    nanosec uint32, frame_id (uint32 length with the NUL, then the bytes), seven float32 (angle
    min / max / increment, time increment, scan time, range min / max), ranges and intensities
    (uint32 count, then float32s). A payload that does not fit raises WireError."""
    buf = memoryview(data).cast("B")
    if len(buf) < 4 or buf[0] != 0 or buf[1] not in (0, 1):
        raise WireError("sensor_msgs/msg/LaserScan: not a plain CDR payload")
    head, floats, count = _LE if buf[1] == 1 else _BE
    body = buf[4:]
    try:
        sec, nanosec, n = head.unpack_from(body, 0)
        if n < 1 or 12 + n > len(body) or body[11 + n] != 0:
            raise WireError("sensor_msgs/msg/LaserScan: bad frame_id")
        frame_id = bytes(body[12 : 11 + n]).decode()
        off = (12 + n + 3) & ~3
        angle_min, _, angle_increment, _, _, range_min, range_max = floats.unpack_from(body, off)
        (n_ranges,) = count.unpack_from(body, off + 28)
        start = off + 32
        if start + 4 * n_ranges + 4 > len(body):
            raise WireError(f"sensor_msgs/msg/LaserScan: {n_ranges} ranges do not fit")
        (n_int,) = count.unpack_from(body, start + 4 * n_ranges)
        if n_int and start + 4 * n_ranges + 4 + 4 * n_int > len(body):
            raise WireError(f"sensor_msgs/msg/LaserScan: {n_int} intensities do not fit")
    except (struct.error, UnicodeDecodeError) as exc:
        raise WireError(f"sensor_msgs/msg/LaserScan: malformed CDR payload: {exc}") from None
    ranges = np.frombuffer(body, dtype="<f4" if buf[1] == 1 else ">f4", count=n_ranges, offset=start)
    if buf[1] == 0:
        ranges = ranges.astype(np.float32)
    # the stamp exactly as time_to_s computes it from the decoded message
    return ScanFields(sec + nanosec * 1e-9, frame_id, angle_min, angle_increment, range_min, range_max, ranges)
