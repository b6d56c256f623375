"""The site model: what lies between a detector and a candidate source, and how much it attenuates.

The LiDAR map sees surfaces, not what they are made of or how thick they are, so the attenuation
comes from a *site model*: closed meshes with a linear attenuation coefficient mu (1/m at 662 keV)
each, as a world file declares them (its solids, its materials and the floor slab).
:meth:`SiteModel.from_world` takes a loaded world (anything with ``all_solids()`` giving
``name``, ``material`` and a trimesh-like ``mesh`` with ``vertices`` and ``faces``, and a
``materials`` dict name -> mu), so the station needs no simulator import: the command line loads
the world and hands it over.

Path lengths along a segment p0 -> p1 (detector -> candidate), per material:

- A convex solid (a box, a drum, a pipe: every vertex lies behind every face plane) is the
  intersection of its face half-spaces n . x <= d. The segment p0 + t u, t in [0, 1], lies inside
  for t_lo <= t <= t_hi with t_lo = max(0, (d - n.p0) / (n.u) over faces with n.u < 0) and
  t_hi = min(1, the same over n.u > 0) (a face parallel to u with p0 in front of it: none); the
  chord is max(0, t_hi - t_lo) |u| (Cyrus-Beck clipping). Exact, vectorised over segments and
  faces, with no edge cases at shared edges; segments whose bounding box misses the solid's are
  skipped.
- Any other closed solid (the port wall with its hole) goes to open3d's ``list_intersections``
  on the ray p0 + t u: each crossing is an entry (s = -1, the face normal against u) or an exit
  (s = +1), and since the infinite ray ends outside, the fraction of the segment inside is
  sum_k s_k min(t_k, 1) (robot_agent.model.chords: the simulator's own equation), with the
  crossings a ray through a shared edge reports twice counted once.

Transmission exp(-sum_m mu_m L_m). A segment that starts inside a solid (the detector never
does) is handled by both: the chord counts from the start.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_agent.model.chords import INTERSECTION_KEYS, crossing_fractions

CONVEX_TOL_M = 1e-6  # a vertex this far in front of a face plane still counts as behind it


@dataclass(frozen=True, slots=True)
class SiteSolid:
    """One closed, outward-wound mesh of one material."""

    name: str
    material: str
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64


@dataclass(frozen=True, slots=True)
class _Convex:
    material: int
    normals: np.ndarray  # (P, 3) unit, outward, one per distinct face plane
    offsets: np.ndarray  # (P,) n . x <= d inside
    lo: np.ndarray
    hi: np.ndarray


def _face_planes(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-15  # degenerate slivers carry no plane
    n = n[ok] / norm[ok, None]
    d = np.einsum("ij,ij->i", n, v[f[ok, 0]])
    return n, d


def _convex_planes(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(normals, offsets) of the distinct face planes if the mesh is convex, else None."""
    n, d = _face_planes(v, f)
    if len(n) < 4 or (v @ n.T - d).max() > CONVEX_TOL_M:
        return None
    key = np.round(np.column_stack((n, d)), 7)  # a box's 12 triangles lie on 6 planes
    _, first = np.unique(key, axis=0, return_index=True)
    first.sort()
    return n[first], d[first]


def _overlap(seg_lo: np.ndarray, seg_hi: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) bool: does each segment's bounding box meet [lo, hi]? (per axis: np.all is slower)"""
    out = (seg_hi[:, 0] >= lo[0]) & (seg_lo[:, 0] <= hi[0])
    for k in (1, 2):
        out &= (seg_hi[:, k] >= lo[k]) & (seg_lo[:, k] <= hi[k])
    return out


class SiteModel:
    """Closed solids with their materials' mu at 662 keV: path lengths and transmission (module doc)."""

    def __init__(self, solids: Iterable[SiteSolid], materials: Mapping[str, float]) -> None:
        self.materials: tuple[str, ...] = tuple(materials)
        self.mu = np.array([float(materials[m]) for m in self.materials])
        self.solids = tuple(solids)
        self._convex: list[_Convex] = []
        concave: list[SiteSolid] = []
        for s in self.solids:
            if s.material not in materials:
                raise ValueError(f"solid {s.name!r}: unknown material {s.material!r}")
            v = np.asarray(s.vertices, dtype=np.float64)
            f = np.asarray(s.faces, dtype=np.int64)
            planes = _convex_planes(v, f)
            if planes is None:
                concave.append(s)
            else:
                self._convex.append(_Convex(self.materials.index(s.material), *planes, v.min(axis=0), v.max(axis=0)))
        self.concave_names = tuple(s.name for s in concave)
        self._scene = None
        if concave:
            self._build_scene(concave)

    def __reduce__(self) -> tuple[Any, ...]:
        # the open3d scene does not pickle (a mission map, estimator included, does): rebuild it
        return (SiteModel, (self.solids, dict(zip(self.materials, self.mu.tolist()))))

    def __deepcopy__(self, memo: dict[int, Any]) -> SiteModel:
        return self  # immutable: a copied mission map shares it

    @classmethod
    def from_world(cls, world: Any) -> SiteModel:
        """From a loaded world (robot_agent.sim.world.World or alike): its solids and the floor."""
        solids = [SiteSolid(s.name, s.material, np.asarray(s.mesh.vertices, dtype=np.float64),
                            np.asarray(s.mesh.faces, dtype=np.int64)) for s in world.all_solids()]
        return cls(solids, dict(world.materials))

    def __repr__(self) -> str:
        return (f"SiteModel({len(self.solids)} solids, {len(self._convex)} convex, "
                f"materials {', '.join(self.materials)})")

    def _build_scene(self, concave: Sequence[SiteSolid]) -> None:
        import open3d as o3d  # only a site with a non-convex solid needs the ray caster

        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        normals, offsets, mats = [], [0], []
        lo, hi = [], []
        for s in concave:
            v = np.asarray(s.vertices, dtype=np.float64)
            f = np.asarray(s.faces, dtype=np.int64)
            self._scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
            nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
            normals.append(nrm)
            offsets.append(offsets[-1] + len(f))
            mats.append(self.materials.index(s.material))
            lo.append(v.min(axis=0))
            hi.append(v.max(axis=0))
        self._concave_normals = np.vstack(normals)
        self._concave_offset = np.array(offsets[:-1], dtype=np.int64)
        self._concave_material = np.array(mats, dtype=np.int64)
        self._concave_lo = np.min(lo, axis=0)
        self._concave_hi = np.max(hi, axis=0)

    # -- path lengths -----------------------------------------------------------------------------

    def path_lengths(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Metres inside each material along each segment p0[i] -> p1[i]: (N, len(materials))."""
        a = np.asarray(p0, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(p1, dtype=np.float64).reshape(-1, 3)
        a, b = np.broadcast_arrays(a, b)
        out = np.zeros((len(a), len(self.materials)))
        if len(a) == 0:
            return out
        u = b - a
        seg_lo, seg_hi = np.minimum(a, b), np.maximum(a, b)
        length = np.linalg.norm(u, axis=1)
        for c in self._convex:
            idx = np.flatnonzero(_overlap(seg_lo, seg_hi, c.lo, c.hi))
            if idx.size:
                out[idx, c.material] += self._chord(c, a[idx], u[idx]) * length[idx]
        if self._scene is not None:
            idx = np.flatnonzero(_overlap(seg_lo, seg_hi, self._concave_lo, self._concave_hi) & (length > 0))
            if idx.size:
                out[idx] += self._concave_lengths(a[idx], u[idx], length[idx])
        return out

    def transmission(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """exp(-sum_m mu_m L_m) along each segment p0[i] -> p1[i]. (N,)"""
        return np.exp(-self.path_lengths(p0, p1) @ self.mu)

    def push_outside(self, points: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        """Points inside a convex solid moved just out through its nearest face (a map's voxel
        centre lies up to half a voxel inside the surface it was seen on); others as they are."""
        q = np.array(points, dtype=np.float64).reshape(-1, 3)
        for c in self._convex:
            idx = np.flatnonzero(_overlap(q, q, c.lo, c.hi))
            if idx.size == 0:
                continue
            depth = q[idx] @ c.normals.T - c.offsets  # all < 0: inside
            face = np.argmax(depth, axis=1)
            d = depth[np.arange(idx.size), face]
            inside = d < 0
            q[idx[inside]] += (eps - d[inside])[:, None] * c.normals[face[inside]]
        return q

    @staticmethod
    def _chord(c: _Convex, p0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Fraction of each segment p0 + t u, t in [0, 1], inside the convex solid."""
        num = c.offsets[None, :] - p0 @ c.normals.T  # >= 0: p0 behind the plane
        den = u @ c.normals.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        t_lo = np.max(np.where(den < 0, t, 0.0), axis=1, initial=0.0)
        t_hi = np.min(np.where(den > 0, t, 1.0), axis=1, initial=1.0)
        parallel_out = np.any((den == 0) & (num < 0), axis=1)
        return np.where(parallel_out, 0.0, np.maximum(t_hi - t_lo, 0.0))

    def _concave_lengths(self, p0: np.ndarray, u: np.ndarray, length: np.ndarray) -> np.ndarray:
        o3d = self._o3d
        rays = np.empty((len(p0), 6), dtype=np.float32)
        rays[:, :3] = p0
        rays[:, 3:] = u
        lx = self._scene.list_intersections(o3d.core.Tensor(rays))
        ray, geom, frac = crossing_fractions({k: lx[k].numpy() for k in INTERSECTION_KEYS},
                                             self._concave_normals, self._concave_offset, u)
        frac = frac * length[ray]
        nm = len(self.materials)
        flat = np.bincount(ray * nm + self._concave_material[geom], weights=frac, minlength=len(p0) * nm)
        return np.maximum(flat.reshape(len(p0), nm), 0.0)  # float32 round-off can leave -1e-8
