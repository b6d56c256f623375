"""Synthetic front-LiDAR scans of a wall with a round port, cast in 2D (no simulator): the wall's
face, the port's channel (its sides at +-c/2 of the axis, as a horizontal scan at the LiDAR's height
cuts them) and a back wall beyond. Used by the port finder's and the assistant's tests; and where a
robot stands against the default world's port wall (the transit's end-to-end tests)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model import frames
from robot_agent.model.geometry import outline
from robot_agent.model.port_finder import PlanarScan, PortSpec
from robot_agent.sim.world_builder import LAYOUT


@dataclass(frozen=True)
class PortScene:
    """A wall whose face passes through ``centre`` with the port's axis along ``yaw`` (odom, m, rad)."""

    centre: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    thickness: float = 0.5
    half_length: float = 2.0  # of the wall along its face
    chord: float = 0.0694  # the port's width at the LiDAR's height
    back: float = 4.0  # a wall this far beyond the face
    has_port: bool = True
    gap_width: float | None = None  # a gap of another width (a doorway), if given

    def segments(self) -> np.ndarray:
        """(k, 2, 2) segments in odom."""
        d = np.array([math.cos(self.yaw), math.sin(self.yaw)])
        left = np.array([-d[1], d[0]])
        c = np.array(self.centre)
        h = (self.gap_width if self.gap_width is not None else self.chord) / 2 if self.has_port else 0.0
        segs = [(c + left * h, c + left * self.half_length), (c - left * h, c - left * self.half_length)]
        if self.has_port:
            for side in (h, -h):
                segs.append((c + left * side, c + left * side + d * self.thickness))
        back = c + d * self.back
        segs.append((back - left * self.half_length * 2, back + left * self.half_length * 2))
        return np.array(segs, dtype=float)


def cast(segments: np.ndarray, origin: np.ndarray, directions: np.ndarray, range_max: float) -> np.ndarray:
    """Distance along each unit direction to the nearest segment, inf beyond range_max."""
    a, e = segments[:, 0], segments[:, 1] - segments[:, 0]  # (k, 2)
    d = directions[:, None, :]  # (n, 1, 2)
    w = a[None, :, :] - origin  # (1, k, 2)
    den = d[..., 0] * e[None, :, 1] - d[..., 1] * e[None, :, 0]  # (n, k)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        u = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / den
    t = np.where((np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1), t, np.inf)
    best = t.min(axis=1)
    best[best > range_max] = np.inf
    return best


def scene_scan(desc: RobotDescription, scene: PortScene, x: np.ndarray, rng: np.random.Generator | None = None,
               dropouts: tuple[int, ...] = ()) -> PlanarScan:
    """The front LiDAR's scan (its spec, its mount at the front leg's end) at pose x in ``scene``."""
    lidar = desc.sensors.lidar_front
    angle_min = -math.radians(lidar.fov_deg) / 2
    mount = frames.front_lidar_in_base(desc, float(x[4]))
    empty = PlanarScan.from_laser(desc, np.zeros(lidar.beams), angle_min, lidar.angle_increment, mount,
                                  (float(x[0]), float(x[1]), float(x[2])))
    r = cast(scene.segments(), empty.origin, empty.directions, lidar.range_m.hi)
    if rng is not None:
        r = r + rng.normal(0.0, lidar.noise_m, r.shape)
    r[list(dropouts)] = np.inf
    return PlanarScan(empty.origin, empty.directions, r, empty.height, empty.heading)


def chord_at_lidar(desc: RobotDescription) -> float:
    """The port's width at the front LiDAR's height (m)."""
    mount = frames.front_lidar_in_base(desc, 0.0)
    return PortSpec.from_description(desc).chord(desc.geometry.wheel_radius + mount[2, 3])


def robot_corners(desc: RobotDescription, x) -> np.ndarray:
    """The plan-view outline's corners at pose x = [p_x, p_y, theta, phi_1, phi_2] (odom, m, rad)."""
    c, s = math.cos(x[2]), math.sin(x[2])
    return np.vstack([r.corners() for r in outline(desc, x[3], x[4])]) @ np.array([[c, s], [-s, c]]) + x[:2]


def wholly_in_the_cell(desc: RobotDescription, x) -> bool:
    """The whole robot beyond the default world's port wall, inside the cell."""
    corners = robot_corners(desc, x)
    return bool(np.all(corners[:, 0] > LAYOUT.wall_x[1]) and np.all(corners[:, 0] < LAYOUT.cell_x)
                and np.all(np.abs(corners[:, 1]) < LAYOUT.half_width))


def wholly_before_the_wall(desc: RobotDescription, x) -> bool:
    """The whole robot on the operators' side of the default world's port wall."""
    return bool(np.all(robot_corners(desc, x)[:, 0] < LAYOUT.wall_x[0]))
