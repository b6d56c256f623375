"""The front LiDAR's scans registered against a 2D map of keyframes.

The registration is Open3D's ICP (point-to-point, ``registration_icp``), run twice: with a wide
correspondence distance from the filter's prediction, then a narrow one. Point-to-point because
the scan and the map are planar: lifted to z = 0 every Open3D estimator but this one solves for
six degrees of freedom, three of which (z, roll, pitch) no planar data constrains. The Kabsch
step of point-to-point stays in the plane by itself.

How well the fit pins the pose is *not* point-to-point's business, though: in a corridor (the
port's tube) every scan point finds a partner whatever the slide along it, and a point-to-point
information matrix would claim the slide is known. The information is therefore computed
point-to-line, from the matched map points' normals n_i (the map's own local line fits):

    r_i = n_i . (R(theta) p_i + t - q_i),   J_i = [n_x, n_y, n_i . (d R(theta)/d theta) p_i]
    H = (k_eff / k) sum_i J_i J_i^T / sigma^2,   cov = H^-1

with sigma the point-to-line RMS (at least the LiDAR's noise). Residuals of neighbouring beams
on one wall are not independent, so the k matched points count as at most ``independent_points``
(k_eff): without that a 600-point scan would claim a precision of a tenth of a millimetre.

The map keeps one point per ``map_voxel_m`` cell (the first to land there), in the map frame,
with a normal per point from Open3D's ``estimate_normals`` on the points extruded to three
heights (so that the flat direction of the neighbourhood is vertical and the normal lies in the
plane, across the wall). It is small: the walls of a 5 m cell at 3 cm are a few thousand points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from . import se2

_REG = o3d.pipelines.registration


@dataclass(frozen=True)
class MatcherConfig:
    map_voxel_m: float = 0.03
    correspondence_m: tuple[float, float] = (0.3, 0.1)  # the widest first search, then the narrow one
    max_iterations: int = 30
    min_points: int = 60  # a scan with fewer usable beams is not matched
    min_fitness: float = 0.5  # share of the scan's points matched within the narrow distance
    normal_radius_m: float = 0.12
    independent_points: int = 100
    noise_floor_m: float = 0.01  # the front LiDAR's range noise (description: sensors.lidar_front.noise_m)


@dataclass(frozen=True)
class Match:
    """One scan's registration: the base's pose in the map, and how much to believe it."""

    pose: np.ndarray  # (x, y, theta) in the map
    fitness: float  # share of the scan's points with a partner within the narrow distance
    rmse_m: float  # point-to-line RMS of the matched points
    covariance: np.ndarray  # (3, 3) of the pose, from the point-to-line information
    matched: int
    ok: bool  # enough points and fitness to be used at all
    reason: str = ""  # why not, when not ok


def scan_points_2d(ranges: np.ndarray, angle_min: float, angle_increment: float,
                   range_min: float, range_max: float) -> np.ndarray:
    """(N, 2) points of a LaserScan's valid beams in the sensor's frame (REP 117: inf is no return)."""
    r = np.asarray(ranges, dtype=float)
    a = angle_min + angle_increment * np.arange(r.size)
    ok = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    return np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])])


def _cloud(xy: np.ndarray, z: float = 0.0) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.column_stack([xy, np.full(len(xy), z)])))


class KeyframeMap:
    """The 2D map the scans are matched against: one point per cell, each with its normal."""

    def __init__(self, config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig()
        self.points = np.zeros((0, 2))
        self._cells: set[tuple[int, int]] = set()
        self._target: o3d.geometry.PointCloud | None = None
        self._normals = np.zeros((0, 2))
        self.keyframes = 0

    def __len__(self) -> int:
        return len(self.points)

    def add(self, points_map: np.ndarray) -> int:
        """Add a scan placed in the map; returns how many new cells it filled."""
        cells = np.floor(np.asarray(points_map) / self.config.map_voxel_m).astype(np.int64)
        _, first = np.unique(cells, axis=0, return_index=True)
        new = [i for i in np.sort(first) if (int(cells[i, 0]), int(cells[i, 1])) not in self._cells]
        self._cells.update((int(cells[i, 0]), int(cells[i, 1])) for i in new)
        if new:
            self.points = np.vstack([self.points, points_map[new]])
            self._target = None
        self.keyframes += 1
        return len(new)

    def target(self) -> tuple[o3d.geometry.PointCloud, np.ndarray]:
        """The map as Open3D's ICP target (z = 0) and its (N, 2) unit normals."""
        if self._target is None:
            h = self.config.normal_radius_m / 2
            n = len(self.points)
            z = np.repeat([0.0, -h, h], n)
            extruded = np.column_stack([np.vstack([self.points] * 3), z])
            layers = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(extruded))
            layers.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=self.config.normal_radius_m, max_nn=30))
            normals = np.asarray(layers.normals)[:n, :2]
            length = np.linalg.norm(normals, axis=1, keepdims=True)
            self._normals = normals / np.maximum(length, 1e-9)
            self._target = _cloud(self.points)
        return self._target, self._normals


class ScanMatcher:
    """Registers scans (base-frame points) against a :class:`KeyframeMap`."""

    def __init__(self, config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig()

    def match(self, scan_base: np.ndarray, guess: np.ndarray, kmap: KeyframeMap, first_search_m: float | None = None
              ) -> Match:
        """The pose of the base in the map that lays ``scan_base`` on the map, from ``guess``;
        the first search looks ``first_search_m`` far (default the config's widest): as far as
        the guess may be wrong, no farther, or a self-similar place lets it slide."""
        cfg = self.config
        if len(scan_base) < cfg.min_points or len(kmap) < cfg.min_points:
            return self._refused(guess, f"{min(len(scan_base), len(kmap))} points (need {cfg.min_points})")
        target, normals = kmap.target()
        source = _cloud(scan_base)
        transform = se2.to_matrix(guess)
        criteria = _REG.ICPConvergenceCriteria(max_iteration=cfg.max_iterations)
        result = None
        wide, narrow = cfg.correspondence_m
        for distance in (wide if first_search_m is None else max(narrow, first_search_m), narrow):
            result = _REG.registration_icp(source, target, distance, transform,
                                           _REG.TransformationEstimationPointToPoint(), criteria)
            transform = result.transformation
        pose = se2.from_matrix(transform)
        pairs = np.asarray(result.correspondence_set)
        if len(pairs) < cfg.min_points or result.fitness < cfg.min_fitness:
            return self._refused(pose, f"fitness {result.fitness:.2f} with {len(pairs)} points", result.fitness)
        p = scan_base[pairs[:, 0]]
        n = normals[pairs[:, 1]]
        rot = se2.rotation(pose[2])
        placed = p @ rot.T + pose[:2]
        residual = np.einsum("ij,ij->i", n, placed - kmap.points[pairs[:, 1]])
        sigma = max(float(np.sqrt(np.mean(residual**2))), cfg.noise_floor_m)
        d_rot = np.column_stack([-placed[:, 1] + pose[1], placed[:, 0] - pose[0]])  # d(R p)/d theta
        jac = np.column_stack([n, np.einsum("ij,ij->i", n, d_rot)])
        weight = min(1.0, cfg.independent_points / len(pairs)) / sigma**2
        info = weight * jac.T @ jac + np.eye(3) * 1e-6  # a slide no line pins is known to ~1 km
        return Match(pose, float(result.fitness), sigma, np.linalg.inv(info), len(pairs), True)

    @staticmethod
    def _refused(pose: np.ndarray, reason: str, fitness: float = 0.0) -> Match:
        return Match(np.asarray(pose, dtype=float), fitness, math.inf, np.eye(3) * 1e6, 0, False, reason)
