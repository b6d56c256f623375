"""Pure geometry for the 3D view: outline and support-polygon line segments, floor picking.

Everything here is numpy in, numpy out, in the frames the scene uses: overlays in base_link
(F_b, r_w above the floor), picks in odom (floor at z = 0).
"""

from __future__ import annotations

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model import geometry


def loop_segments(polygon_xy: np.ndarray, z: float) -> np.ndarray:
    """(N, 2, 3) segments closing the polygon (N corners) at height z."""
    p = np.asarray(polygon_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return np.zeros((0, 2, 3))
    a = np.column_stack((p, np.full(len(p), z)))
    b = np.roll(a, -1, axis=0)
    return np.stack((a, b), axis=1)


def outline_segments(desc: RobotDescription, phi1: float, phi2: float, z: float) -> np.ndarray:
    """The plan-view outline (body, legs, wheels rectangles) as segments at height z, in F_b."""
    rects = geometry.outline(desc, phi1, phi2)
    return np.concatenate([loop_segments(r.corners(), z) for r in rects])


def support_segments(desc: RobotDescription, phi1: float, phi2: float,
                     z: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(segments of the support polygon, CoM xy, support margin m) in F_b."""
    bal = geometry.balance(desc, phi1, phi2)
    return loop_segments(bal.support, z), np.asarray(bal.com_xy, dtype=np.float64), float(bal.support_margin)


def ray_floor(origin: np.ndarray | tuple, direction: np.ndarray | tuple, floor_z: float = 0.0,
              max_range: float = 50.0) -> np.ndarray | None:
    """Where a view ray meets the floor plane z = floor_z, or None (parallel, behind, too far)."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    if d[2] > -1e-6:
        return None
    t = (floor_z - o[2]) / d[2]
    if t <= 0:
        return None
    p = o + t * d
    if np.linalg.norm(p[:2] - o[:2]) > max_range:
        return None
    return p


def yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    """viser's (w, x, y, z) quaternion of a rotation about +z."""
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def matrix_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """viser's (w, x, y, z) quaternion of a rotation matrix."""
    from robot_agent.model.frames import quaternion_xyzw

    x, y, z, w = quaternion_xyzw(np.asarray(r, dtype=np.float64))
    return (float(w), float(x), float(y), float(z))
