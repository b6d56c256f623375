"""Chords of segments through closed meshes, from the crossings a ray caster lists: pure numpy.

The ray of segment i is p0 + t u_i, t > 0 (u_i = p1 - p0), cast with open3d's
``RaycastingScene.list_intersections``; this module takes what that returns as numpy arrays
(``ray_splits``, ``geometry_ids``, ``primitive_ids``, ``t_hit``: :data:`INTERSECTION_KEYS`), so
it needs no open3d. For a closed, outward-wound mesh each crossing is an entry (the face normal
opposes the ray, s = -1) or an exit (s = +1). Since the ray ends outside every solid, the
fraction of the segment inside a solid is

    sum over that solid's crossings of  s_k * min(t_k, 1)

(an entry at 0.2 and exit at 0.5 give 0.3; a start inside a solid, with only an exit at 0.3,
gives 0.3; crossings past the segment's end cancel). Crossings of one solid at (almost) the same
t with the same sign, which a ray through a shared edge can report twice, count once.

Used by the simulator's ray caster (robot_agent.sim.raycast) and the station's site model
(groundstation.mapping.attenuation): one equation for both.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

# The arrays of list_intersections that crossing_fractions reads.
INTERSECTION_KEYS = ("ray_splits", "geometry_ids", "primitive_ids", "t_hit")
# Two crossings of one solid closer than this (in units of the segment) with the same sign are one.
DUPLICATE_T = 1e-7


def crossing_fractions(intersections: Mapping[str, np.ndarray], face_normals: np.ndarray,
                       face_offset: np.ndarray, directions: np.ndarray,
                       duplicate_t: float = DUPLICATE_T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ray, geometry id, s_k min(t_k, 1)) of every distinct crossing (module doc), sorted by ray,
    geometry, sign and t; empty arrays where nothing is crossed.

    ``intersections``: the :data:`INTERSECTION_KEYS` arrays of list_intersections as numpy.
    ``face_normals``: every geometry's face normals stacked in geometry order (any length: only
    their sign against the ray counts), ``face_offset[g]`` the row of geometry g's first face.
    ``directions``: (N, 3) the rays' directions u, as cast (float64)."""
    splits = np.asarray(intersections["ray_splits"]).astype(np.int64)
    if splits[-1] == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy(), np.zeros(0)
    ray = np.repeat(np.arange(len(directions)), np.diff(splits))
    geom = np.asarray(intersections["geometry_ids"]).astype(np.int64)
    t = np.asarray(intersections["t_hit"]).astype(np.float64)
    prim = np.asarray(intersections["primitive_ids"]).astype(np.int64)
    normal = face_normals[face_offset[geom] + prim]
    sign = np.where(np.einsum("ij,ij->i", normal, directions[ray]) > 0, 1.0, -1.0)
    # drop repeated crossings (same ray, solid and sign at the same t)
    order = np.lexsort((t, sign, geom, ray))
    ray, geom, t, sign = ray[order], geom[order], t[order], sign[order]
    keep = np.ones(len(t), dtype=bool)
    same = (ray[1:] == ray[:-1]) & (geom[1:] == geom[:-1]) & (sign[1:] == sign[:-1])
    keep[1:] = ~(same & (t[1:] - t[:-1] < duplicate_t))
    ray, geom, t, sign = ray[keep], geom[keep], t[keep], sign[keep]
    return ray, geom, sign * np.minimum(t, 1.0)
