"""2D LiDAR model: one ray cast per scan, Gaussian range noise, dropouts, ROS range conventions.

Frames and conventions
----------------------
- Sensor frame: x forward, y left, z up (REP 103). The scan plane is the sensor's x-y plane.
  Beam i points at angle a_i = angle_min + i * angle_increment about the sensor's +z, counter-
  clockwise from +x: local direction (cos a_i, sin a_i, 0), with angle_min = -fov/2 and
  angle_increment = fov / (beams - 1) from the description, so the beams span [-fov/2, +fov/2]
  exactly (sensor_msgs/LaserScan: angle_min, angle_max = -angle_min, angle_increment).
- ``scan(pose)`` takes the sensor's pose in the world: a 4x4 homogeneous transform
  T_world_sensor, or ``scan(position, rotation)`` with a (3,) position and a 3x3 rotation whose
  columns are the sensor axes in the world. The caller (the agent) composes that pose.
- Front LiDAR: mounted level, so its sensor frame is the leg end's frame, scan plane horizontal.
- Top LiDAR: scans a vertical plane. Its sensor pose is T_world_pan * R_mount with
  ``R_mount = top_lidar_mount_rotation()``, a +90 deg roll about the sensor's x: the beam at angle
  a then points along (cos a, 0, sin a) of the pan unit's frame (a = 0 forward, +90 deg straight
  up, -90 deg straight down; the 270 deg fan's 90 deg blind sector faces backwards). The pan
  unit's yaw (and tilt) turn that plane; sweeping the pan gives the 3D cloud.

Range values (REP 117): a return farther than range_max, no return at all, and a dropout are
``+inf``; a return nearer than range_min is ``-inf``. Every finite value lies in
[range_min, range_max]. Noise is added before the limits are applied, as in a real sensor.
Beams are cast all at once at the pose given (no motion within a scan).
"""

from __future__ import annotations

import math

import numpy as np

from robot_agent.description import Lidar
from robot_agent.model import frames
from robot_agent.sim.raycast import Raycaster

NO_RETURN = math.inf  # REP 117: out of range (too far) or nothing returned
TOO_CLOSE = -math.inf  # REP 117: nearer than range_min


def top_lidar_mount_rotation() -> np.ndarray:
    """Rotation of the top LiDAR's sensor frame in the pan unit's frame: +90 deg roll about x.

    Sensor x = pan x (forward), sensor y = pan z (up), sensor z = -pan y: the scan plane (sensor
    x-y) becomes the pan unit's vertical x-z plane, positive beam angles pointing up.
    """
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _pose(pose: np.ndarray, rotation: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if rotation is None:
        t = np.asarray(pose, dtype=float)
        if t.shape != (4, 4):
            raise ValueError(f"a sensor pose is a 4x4 transform or (position, rotation); got shape {t.shape}")
        return t[:3, 3], t[:3, :3]
    p = np.asarray(pose, dtype=float).reshape(3)
    r = np.asarray(rotation, dtype=float)
    if r.shape != (3, 3):
        raise ValueError(f"rotation must be 3x3, got {r.shape}")
    return p, r


class LidarModel:
    """A planar LiDAR of the description's spec, casting into a world."""

    def __init__(self, spec: Lidar, raycaster: Raycaster, rng: np.random.Generator | None = None) -> None:
        self.spec = spec
        self.raycaster = raycaster
        self.rng = rng if rng is not None else np.random.default_rng()
        self.angle_min = -math.radians(spec.fov_deg) / 2
        self.angle_max = -self.angle_min
        self.angle_increment = spec.angle_increment
        self.range_min = spec.range_m.lo
        self.range_max = spec.range_m.hi
        self.angles = frames.beam_angles(spec.beams, self.angle_min, self.angle_increment)
        self.local_directions = frames.beam_directions(spec.beams, self.angle_min, self.angle_increment)
        self.scan_time = 1.0 / spec.rate_hz

    @property
    def beams(self) -> int:
        return self.spec.beams

    def rays(self, pose: np.ndarray, rotation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World-frame (origins, unit directions), each (beams, 3), of one scan at this pose."""
        p, r = _pose(pose, rotation)
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-6):
            raise ValueError("the sensor rotation is not orthonormal")
        directions = self.local_directions @ r.T
        return np.broadcast_to(p, directions.shape), directions

    def ideal_ranges(self, pose: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
        """Noise-free distances to the first surface (inf on no hit), before range limits."""
        origins, directions = self.rays(pose, rotation)
        return self.raycaster.ranges(origins, directions, unit=True)  # a rotation keeps them unit

    def apply_sensor(self, true_ranges: np.ndarray) -> np.ndarray:
        """Noise, dropouts and range limits applied to noise-free distances."""
        r = np.asarray(true_ranges, dtype=float)
        measured = r + self.rng.normal(0.0, self.spec.noise_m, r.shape) if self.spec.noise_m > 0 else r.copy()
        measured[~np.isfinite(r)] = NO_RETURN
        measured[measured > self.range_max] = NO_RETURN
        measured[measured < self.range_min] = TOO_CLOSE
        if self.spec.dropout > 0:
            measured[self.rng.random(r.shape) < self.spec.dropout] = NO_RETURN
        return measured

    def scan(self, pose: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
        """One scan at the sensor pose (4x4, or position and rotation): ranges (beams,), REP 117."""
        return self.apply_sensor(self.ideal_ranges(pose, rotation))
