"""The dose-rate layer: the modelled ambient dose equivalent rate H*(10) on the map's surfaces.

For the estimated Cs-137 sources (groundstation.mapping.gamma_sources), at a surface point q

    H*(10) rate = sum_k  GAMMA_H10 * A_k[MBq] * T_k(q) / max(r_k, R_MIN)^2      (uSv/h)

with r_k = |q - s_k| (m) and T_k the transmission through the site model along s_k -> q
(groundstation.mapping.attenuation), uncollided photons only: behind a shield the scattered
build-up is left out, so there the rate is a lower bound. The map's points are voxel centres,
up to half a voxel inside the solid whose surface was seen, so a point inside a (convex) solid
of the site model is first moved out through that solid's nearest face: the face it was seen on
as long as the solid is thicker than a voxel. The rate is then the one on the air side of the
surface, where a person or instrument would be (the far face of a shield reads shielded).

GAMMA_H10 comes from the physics rather than a table: 0.851 photons of 662 keV per decay
(robot_agent.model.detector) times the fluence-to-H*(10) coefficient at 662 keV, 3.73 pSv cm^2
(ICRP Publication 74 (1996), Table A.21: 3.44 at 0.6 MeV and 4.38 at 0.8 MeV, interpolated
linearly), over 4 pi: 0.0909 uSv m^2 / (h MBq). Handbooks list about 0.09 for Cs-137 in
equilibrium with Ba-137m (e.g. Delacroix et al., Radiation Protection Dosimetry 98 (2002) 1).

The layer is computed on at most ``DOSE_POINTS`` of the map's voxel centres, evenly thinned.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from robot_agent.model.detector import CS137_GAMMA_YIELD

H10_PER_FLUENCE_662_SV_M2 = 3.73e-12 * 1e-4  # ICRP 74 at 662 keV: pSv cm^2 -> Sv m^2
GAMMA_H10_USV_M2_PER_H_MBQ = CS137_GAMMA_YIELD * H10_PER_FLUENCE_662_SV_M2 / (4 * math.pi) * 1e6 * 3600 * 1e6
R_MIN_M = 0.05  # closer than this a point source's 1/r^2 says nothing about a surface
DOSE_POINTS = 5_000  # the live scene sends them to every browser on each new estimate


def dose_rates(points: np.ndarray, positions: np.ndarray, activities_bq: np.ndarray,
               site: Any | None = None) -> np.ndarray:
    """H*(10) rate (uSv/h) at each point from point sources, attenuated through ``site`` if given."""
    q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if site is not None:
        q = site.push_outside(q)
    out = np.zeros(len(q))
    for s, a in zip(np.asarray(positions, dtype=float).reshape(-1, 3), np.asarray(activities_bq, dtype=float)):
        d = s - q
        r = np.linalg.norm(d, axis=1)
        rate = GAMMA_H10_USV_M2_PER_H_MBQ * (a * 1e-6) / np.maximum(r, R_MIN_M) ** 2
        if site is not None:
            rate *= site.transmission(np.broadcast_to(s, q.shape), q)
        out += rate
    return out


def surface_sample(voxel_map: Any, max_points: int = DOSE_POINTS) -> np.ndarray:
    """At most max_points of the map's voxel centres (float32, evenly thinned)."""
    pts = voxel_map.points()
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).round().astype(np.int64)]
    return pts
