"""LaserScan ranges to points in odom.

Beam i points at a_i = angle_min + i * angle_increment about the sensor's +z, counter-clockwise
from +x, i.e. along (cos a_i, sin a_i, 0) in the sensor frame (sensor_msgs/LaserScan and
robot_agent.model.frames.beam_directions). REP 117: +inf (no return / too far) and -inf (too near) and NaN are not
points; only finite ranges are. Optional range_min / range_max also drop finite values outside
[range_min, range_max] (a real sensor's out-of-spec values; the agent never sends any).

The whole scan is placed with one pose (the pose at the scan's stamp): the sensors scan in well
under the pose's rate of change when the robot stops to sweep (stop, sweep, move on).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from robot_agent.model.frames import beam_directions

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
    if ok.all():
        local = d * r[:, None]
    else:
        local = d[ok] * r[ok, None]
    # p_odom = R p_local + t; the local z is 0, so only R's first two columns matter.
    return local[:, :2] @ t[:3, :2].T + t[:3, 3]


def scan_message_points(msg: Any, poses: PoseBuffer) -> np.ndarray | None:
    """Points in odom of a decoded sensor_msgs/LaserScan, placed with the pose buffer at the scan's
    stamp in its header's frame ("lidar_top" or "lidar_front"); None when the pose is not known
    at that stamp (too old, or ahead of the odometry received so far)."""
    t = poses.sensor_at(msg.header.frame_id, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
    if t is None:
        return None
    return scan_points(msg.ranges, msg.angle_min, msg.angle_increment, t,
                       range_min=msg.range_min, range_max=msg.range_max)
