"""The simulated facility: a validated world file, its solids, materials, sources and start pose.

A world is a folder ``<name>/`` holding ``world.toml`` and the mesh files it names (PLY, OBJ or
STL, in metres, in the world frame F_I: z up, the floor at z = 0). ``load_world`` validates the
file (unknown keys refused; a bad file gives one line naming the file and the field) and loads the
meshes with trimesh; every solid must be a closed, consistently wound surface, because the gamma
model needs path lengths *inside* solids and the plan view needs closed cross-sections.

The floor is not a solid in the file: the world adds a slab under z = 0 (``floor_mesh``) of the
material named in ``[floor]`` so LiDAR beams that point down find it.

Plan view: ``obstacles_2d(z_lo, z_hi)`` slices every solid at a few heights in the band and takes
the union of the cross-sections; ``collides`` checks plan-view polygons against them. The robot's
plan-view outline (SPEC section 1, ``robot_agent.model.geometry.outline``) is its extent at the
wheel axles, so the start pose is checked in a band around the axle height
(``robot_collision_band``), where the round 150 mm port shows as a gap of 142 to 150 mm.

In 3D: ``slices(heights)`` keeps the sections at many heights side by side in one STRtree. The
simulated robot's body is checked in those (robot_agent.sim.clearance: the wheels' circles, the
round tubes and the sensor head at the arm's lift, each cut at every height), which is how the
round port is met: near the floor a wheel has about 2 mm to spare either side, and only a lowered
head fits under the port's top.

Minimal world file::

    name = "demo"
    [floor]
    material = "concrete"
    [materials.concrete]
    mu_per_m = 17.8            # linear attenuation coefficient at 662 keV, 1/m
    [[solids]]
    name = "wall"
    mesh = "wall.ply"
    material = "concrete"
    [[sources]]
    name = "s1"
    position = [1.0, 0.0, 0.2]
    activity_bq = 1.0e8
    [robot]
    x = 0.0
    y = 0.0
    theta_deg = 0.0
    legs_deg = [0.0, 0.0]
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import reduce
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import shapely
import trimesh
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from shapely.geometry.base import BaseGeometry

from robot_agent.description import ASSETS_DIR, Positive, RobotDescription, Vec3, load_description
from robot_agent.model.geometry import outline

WORLDS_DIR = ASSETS_DIR / "worlds"
DEFAULT_WORLD = WORLDS_DIR / "cell" / "world.toml"
WORLD_FILE_NAME = "world.toml"
MESH_SUFFIXES = (".ply", ".obj", ".stl")

FLOOR_Z = 0.0
FLOOR_NAME = "floor"
FLOOR_THICKNESS_M = 0.3  # the slab under z = 0 that LiDAR beams pointing down find
FLOOR_MARGIN_M = 5.0  # how far the floor slab reaches beyond everything else in the world

# Collision band: the axle height +- this (a slicing choice, not a robot number; see module doc).
AXLE_BAND_HALF_HEIGHT_M = 0.01
# Heights sampled in a band by obstacles_2d (at least the two ends).
BAND_SAMPLES = 5
# World.slices lays its sections side by side along x with this much room around the solids (m):
# a shape within it of the world's solids meets only its own slice's sections.
SLICE_MARGIN_M = 100.0

Name = Annotated[str, Field(min_length=1)]


class WorldError(ValueError):
    """A world that cannot be used; the message is one line naming the file and the field."""


# --------------------------------------------------------------------------- the file schema


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MaterialSpec(_Model):
    mu_per_m: Positive  # linear attenuation coefficient at 662 keV (Cs-137), 1/m


class SolidSpec(_Model):
    name: Name
    mesh: Name  # a file in the world's folder (or a path relative to it)
    material: Name


class SourceSpec(_Model):
    name: Name
    isotope: Literal["Cs-137"] = "Cs-137"
    position: Vec3
    activity_bq: Positive


class RobotStartSpec(_Model):
    x: float
    y: float
    theta_deg: float
    legs_deg: tuple[float, float]


class FloorSpec(_Model):
    material: Name


class WorldFile(_Model):
    name: Name
    description: str = ""
    floor: FloorSpec
    materials: Annotated[dict[str, MaterialSpec], Field(min_length=1)]
    solids: list[SolidSpec] = []
    sources: list[SourceSpec] = []
    robot: RobotStartSpec


# --------------------------------------------------------------------------- the loaded world


@dataclass(frozen=True, slots=True)
class Solid:
    name: str
    material: str
    mesh: trimesh.Trimesh


@dataclass(frozen=True, slots=True)
class Source:
    name: str
    position: np.ndarray  # (3,) in F_I, metres
    activity_bq: float
    isotope: str = "Cs-137"


@dataclass(frozen=True, slots=True)
class SliceTree:
    """Plan-view sections of every solid at several heights, in one STRtree: the section at
    ``heights[k]`` is shifted by ``k * stride`` along x, so one query checks shapes of every slice
    (each shifted the same way, :meth:`shifted`) against their own slice only."""

    heights: tuple[float, ...]
    stride: float
    tree: shapely.STRtree
    names: np.ndarray  # the solid of each part in the tree

    def shifted(self, slice_index: np.ndarray) -> np.ndarray:
        """The x shift (m) of each given slice index."""
        return np.asarray(slice_index, dtype=float) * self.stride

    def hits(self, geometries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(index of the shape, solid name) for every shifted shape that touches a section."""
        if len(geometries) == 0 or len(self.names) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=object)
        shape, part = self.tree.query(geometries, predicate="intersects")
        return shape, self.names[part]


@dataclass(frozen=True, slots=True)
class StartPose:
    x: float
    y: float
    theta: float  # rad
    legs: tuple[float, float]  # (phi_1, phi_2), rad


def robot_collision_band(desc: RobotDescription) -> tuple[float, float]:
    """The height band (m) in which the plan-view outline is checked: the wheel axles +- a little."""
    axle = desc.geometry.wheel_radius
    return (axle - AXLE_BAND_HALF_HEIGHT_M, axle + AXLE_BAND_HALF_HEIGHT_M)


def robot_outline(
    desc: RobotDescription, x: float, y: float, theta: float, phi1: float, phi2: float
) -> list[shapely.Polygon]:
    """The robot's plan-view outline rectangles (SPEC section 1) as shapely polygons in F_I."""
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    offset = np.array([x, y])
    return [shapely.Polygon(r.corners() @ rot.T + offset) for r in outline(desc, phi1, phi2)]


def section(mesh: trimesh.Trimesh, z: float) -> BaseGeometry:
    """The cross-section of a closed mesh with the plane at height z, as a shapely (Multi)Polygon.

    The plane's crossing points are computed once per mesh edge (from the edge's vertices in a
    fixed order) so that the segments of neighbouring faces meet exactly; the closed rings are
    polygonised and combined by the even-odd rule (the symmetric difference of the rings), which
    makes holes holes and islands islands.
    """
    lo, hi = mesh.bounds[:, 2]
    if not lo < z < hi:
        return shapely.Polygon()
    vz = mesh.vertices[:, 2]
    span = hi - lo
    for _ in range(8):  # a vertex exactly on the plane would make a degenerate crossing: nudge
        if np.min(np.abs(vz - z)) > 1e-9 * max(span, 1.0):
            break
        z += 1e-7 * max(span, 1.0)
    above = vz > z
    faces = mesh.faces
    n_above = above[faces].sum(axis=1)
    faces = faces[(n_above == 1) | (n_above == 2)]
    if len(faces) == 0:
        return shapely.Polygon()
    edges = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)  # (F, 3, 2)
    crosses = above[edges[..., 0]] != above[edges[..., 1]]  # exactly two per face
    pairs = np.sort(edges[crosses].reshape(-1, 2), axis=1)  # (2F, 2), each edge in a fixed order
    a, b = mesh.vertices[pairs[:, 0]], mesh.vertices[pairs[:, 1]]
    t = (z - a[:, 2]) / (b[:, 2] - a[:, 2])
    points = (a + t[:, None] * (b - a))[:, :2].reshape(-1, 2, 2)
    faces_2d = shapely.get_parts(shapely.polygonize(shapely.linestrings(points)))
    rings = [shapely.Polygon(p.exterior) for p in faces_2d if not p.is_empty]
    if not rings:
        return shapely.Polygon()
    return reduce(shapely.symmetric_difference, rings)


def _as_geometries(polygons: Iterable[BaseGeometry | np.ndarray]) -> np.ndarray:
    """Shapely geometries from geometries or (k, 2) corner arrays (corner arrays in one vectorised call)."""
    items = list(polygons)
    if items and all(not isinstance(p, BaseGeometry) for p in items):
        arrays = [np.asarray(p, dtype=float) for p in items]
        if len({a.shape for a in arrays}) == 1:
            return shapely.polygons(np.stack(arrays))
    polygons = [p if isinstance(p, BaseGeometry) else shapely.Polygon(np.asarray(p, dtype=float)) for p in items]
    return np.array(polygons, dtype=object)


class World:
    """Solids, materials, sources and the robot's start; plan-view obstacles for collisions."""

    def __init__(
        self,
        name: str,
        solids: Sequence[Solid],
        materials: dict[str, float],
        sources: Sequence[Source],
        start: StartPose,
        floor_material: str,
        *,
        collision_band: tuple[float, float],
        source_file: Path | None = None,
    ) -> None:
        self.name = name
        self.solids: tuple[Solid, ...] = tuple(solids)
        self.materials: dict[str, float] = dict(materials)
        self.sources: tuple[Source, ...] = tuple(sources)
        self.start = start
        self.floor_material = floor_material
        self.collision_band = collision_band
        self.source_file = source_file
        self._by_name = {s.name: s for s in self.solids}
        self._trees: dict[tuple[float, float, int], tuple[shapely.STRtree, np.ndarray]] = {}
        self._obstacles: dict[tuple[float, float, int], dict[str, BaseGeometry]] = {}
        self._slices: dict[tuple[float, ...], SliceTree] = {}
        self._floor: Solid | None = None
        for s in self.solids:
            if s.material not in self.materials:
                raise WorldError(f"solid {s.name!r}: unknown material {s.material!r}")
        if floor_material not in self.materials:
            raise WorldError(f"floor: unknown material {floor_material!r}")

    def __repr__(self) -> str:
        return f"World({self.name!r}, {len(self.solids)} solids, {len(self.sources)} sources)"

    def solid(self, name: str) -> Solid:
        if name == FLOOR_NAME:
            return self.floor
        return self._by_name[name]

    def mu(self, material: str) -> float:
        """Linear attenuation coefficient of a material at 662 keV, 1/m."""
        return self.materials[material]

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds of the solids, the sources and the start (not the floor)."""
        pts = [np.array([[self.start.x, self.start.y, FLOOR_Z]])]
        pts += [s.mesh.bounds for s in self.solids]
        pts += [src.position[None, :] for src in self.sources]
        allp = np.vstack(pts)
        return np.array([allp.min(axis=0), allp.max(axis=0)])

    @property
    def floor(self) -> Solid:
        """The floor: a slab of floor_material under z = 0, reaching well beyond the world."""
        if self._floor is None:
            (x0, y0, _), (x1, y1, _) = self.bounds
            m = FLOOR_MARGIN_M
            ext = (x1 - x0 + 2 * m, y1 - y0 + 2 * m, FLOOR_THICKNESS_M)
            centre = ((x0 + x1) / 2, (y0 + y1) / 2, FLOOR_Z - FLOOR_THICKNESS_M / 2)
            mesh = trimesh.creation.box(extents=ext, transform=trimesh.transformations.translation_matrix(centre))
            self._floor = Solid(FLOOR_NAME, self.floor_material, mesh)
        return self._floor

    def all_solids(self) -> tuple[Solid, ...]:
        """The solids of the file and then the floor: what the ray caster sees."""
        return (*self.solids, self.floor)

    # ----------------------------------------------------------------------- plan view

    def obstacles_2d(self, z_lo: float, z_hi: float, samples: int = BAND_SAMPLES) -> dict[str, BaseGeometry]:
        """Plan-view cross-section of every solid in the band z_lo..z_hi (m), by solid name.

        The union of the sections at ``samples`` evenly spaced heights, ends included: whatever
        any of those heights meets. The floor (below z = 0) never appears. Solids that the band
        misses are left out.
        """
        if not 0.0 < z_lo <= z_hi:
            raise ValueError(f"band must satisfy 0 < z_lo <= z_hi, got ({z_lo}, {z_hi})")
        key = (float(z_lo), float(z_hi), int(samples))
        if key not in self._obstacles:
            heights = np.linspace(z_lo, z_hi, max(int(samples), 2)) if z_hi > z_lo else np.array([z_lo])
            result: dict[str, BaseGeometry] = {}
            for s in self.solids:
                lo, hi = s.mesh.bounds[:, 2]
                cuts = [section(s.mesh, float(z)) for z in heights if lo < z < hi]
                cuts = [c for c in cuts if not c.is_empty]
                if cuts:
                    result[s.name] = shapely.union_all(cuts)
            self._obstacles[key] = result
        return self._obstacles[key]

    def _tree(self, band: tuple[float, float] | None) -> tuple[shapely.STRtree, np.ndarray]:
        z_lo, z_hi = band if band is not None else self.collision_band
        key = (float(z_lo), float(z_hi), BAND_SAMPLES)
        if key not in self._trees:
            parts: list[BaseGeometry] = []
            names: list[str] = []
            for name, geom in self.obstacles_2d(z_lo, z_hi).items():
                for part in shapely.get_parts(geom):
                    shapely.prepare(part)
                    parts.append(part)
                    names.append(name)
            self._trees[key] = (shapely.STRtree(parts), np.array(names, dtype=object))
        return self._trees[key]

    def collides(
        self, polygons: Iterable[BaseGeometry | np.ndarray], band: tuple[float, float] | None = None
    ) -> list[str]:
        """Names of the solids that any of the given plan-view polygons (in F_I) touches, sorted.

        ``polygons`` are shapely geometries or (k, 2) corner arrays, e.g. ``robot_outline(...)``;
        the band defaults to the world's collision band. Fast: an STRtree of prepared parts.
        """
        geoms = _as_geometries(polygons)
        if len(geoms) == 0:
            return []
        tree, names = self._tree(band)
        if len(names) == 0:
            return []
        hits = tree.query(geoms, predicate="intersects")
        return sorted(set(names[hits[1]].tolist()))

    def slices(self, heights: Sequence[float]) -> SliceTree:
        """The sections of every solid at each of ``heights`` (m, > 0), side by side (built once
        per set of heights: the 3D clearance of robot_agent.sim.clearance checks in these)."""
        key = tuple(float(z) for z in heights)
        if key not in self._slices:
            (x0, _, _), (x1, _, _) = self.bounds
            stride = (x1 - x0) + 2 * SLICE_MARGIN_M
            parts: list[BaseGeometry] = []
            names: list[str] = []
            for k, z in enumerate(key):
                for name, geom in self.obstacles_2d(z, z).items():
                    for part in shapely.get_parts(shapely.transform(geom, lambda c, dx=k * stride: c + (dx, 0.0))):
                        shapely.prepare(part)
                        parts.append(part)
                        names.append(name)
            self._slices[key] = SliceTree(key, stride, shapely.STRtree(parts), np.array(names, dtype=object))
        return self._slices[key]

    def clearance(
        self, polygons: Iterable[BaseGeometry | np.ndarray], band: tuple[float, float] | None = None
    ) -> float:
        """Smallest distance (m) from the polygons to any obstacle in the band (0 when touching)."""
        geoms = _as_geometries(polygons)
        tree, names = self._tree(band)
        if len(names) == 0 or len(geoms) == 0:
            return math.inf
        union = shapely.union_all(geoms)
        return float(min(shapely.distance(union, g) for g in tree.geometries))


# --------------------------------------------------------------------------- loading


def _where(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _item_name(data: dict[str, Any], loc: tuple[Any, ...]) -> str:
    if len(loc) >= 2 and loc[0] in ("solids", "sources") and isinstance(loc[1], int):
        try:
            name = data[loc[0]][loc[1]].get("name")
        except (AttributeError, IndexError, KeyError, TypeError):
            return ""
        if isinstance(name, str):
            return f" ({loc[0][:-1]} {name!r})"
    return ""


def _describe(path: Path, data: dict[str, Any], err: ValidationError) -> str:
    first = err.errors()[0]
    loc = tuple(first["loc"])
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{path}: field '{_where(loc)}'{_item_name(data, loc)}: {first['msg']}{more}"


def resolve_world_path(world: str | Path | None) -> Path:
    """A world.toml path from a path to the file, its folder, or the name of a folder in assets/worlds."""
    if world is None:
        return DEFAULT_WORLD
    p = Path(world)
    if p.is_dir():
        return p / WORLD_FILE_NAME
    if not p.exists() and not p.suffix and len(p.parts) == 1 and (WORLDS_DIR / p).is_dir():
        return WORLDS_DIR / p / WORLD_FILE_NAME
    return p


def parse_world_file(text: str, source: str | Path = "<string>") -> WorldFile:
    """Validate world TOML text; raise :class:`WorldError` naming the bad field."""
    path = Path(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(f"{path}: not valid TOML: {exc}") from None
    try:
        spec = WorldFile.model_validate(data)
    except ValidationError as exc:
        raise WorldError(_describe(path, data, exc)) from None
    _cross_check(path, spec)
    return spec


def _cross_check(path: Path, spec: WorldFile) -> None:
    known = ", ".join(sorted(spec.materials))
    if spec.floor.material not in spec.materials:
        raise WorldError(f"{path}: field 'floor.material': unknown material {spec.floor.material!r} (known: {known})")
    seen: set[str] = {FLOOR_NAME}
    for i, s in enumerate(spec.solids):
        if s.name in seen:
            raise WorldError(f"{path}: field 'solids[{i}].name': duplicate or reserved solid name {s.name!r}")
        seen.add(s.name)
        if s.material not in spec.materials:
            raise WorldError(f"{path}: field 'solids[{i}].material' (solid {s.name!r}): "
                             f"unknown material {s.material!r} (known: {known})")
        if Path(s.mesh).suffix.lower() not in MESH_SUFFIXES:
            raise WorldError(f"{path}: field 'solids[{i}].mesh' (solid {s.name!r}): "
                             f"{s.mesh!r} is not one of {', '.join(MESH_SUFFIXES)}")
    names: set[str] = set()
    for i, src in enumerate(spec.sources):
        if src.name in names:
            raise WorldError(f"{path}: field 'sources[{i}].name': duplicate source name {src.name!r}")
        names.add(src.name)
        if src.position[2] < FLOOR_Z:
            raise WorldError(f"{path}: field 'sources[{i}].position' (source {src.name!r}): "
                             f"z = {src.position[2]} is below the floor (z = 0)")


def load_mesh(path: Path) -> trimesh.Trimesh:
    """Load one closed mesh (PLY, OBJ or STL), outward-facing; raise ValueError saying what is wrong."""
    if not path.is_file():
        raise ValueError(f"mesh file not found: {path}")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds for a corrupt file
        raise ValueError(f"cannot read mesh {path}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh {path} has no triangles")
    if not mesh.is_watertight:
        raise ValueError(f"mesh {path} is not closed (watertight): path lengths inside it would be wrong")
    if not mesh.is_winding_consistent:
        raise ValueError(f"mesh {path} has inconsistent face winding")
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def load_world(world: str | Path | None = None, desc: RobotDescription | None = None) -> World:
    """Load and validate a world (default: assets/worlds/cell); see :func:`resolve_world_path`.

    ``desc`` (default: the robot description) sets the collision band and checks that the robot's
    start lies within its joint limits and clear of every solid.
    """
    path = resolve_world_path(world)
    desc = desc if desc is not None else load_description()
    try:
        text = path.read_text()
    except OSError as exc:
        raise WorldError(f"{path}: cannot read world file: {exc.strerror}") from None
    spec = parse_world_file(text, path)
    solids = []
    for i, s in enumerate(spec.solids):
        try:
            mesh = load_mesh((path.parent / s.mesh).resolve())
        except ValueError as exc:
            raise WorldError(f"{path}: field 'solids[{i}].mesh' (solid {s.name!r}): {exc}") from None
        solids.append(Solid(s.name, s.material, mesh))
    sources = [Source(src.name, np.array(src.position, dtype=float), src.activity_bq, src.isotope)
               for src in spec.sources]
    r = spec.robot
    start = StartPose(r.x, r.y, math.radians(r.theta_deg), (math.radians(r.legs_deg[0]), math.radians(r.legs_deg[1])))
    for j, (phi, lim) in enumerate(zip(start.legs, desc.limits.legs)):
        if not lim.contains(phi):
            raise WorldError(f"{path}: field 'robot.legs_deg[{j}]': {r.legs_deg[j]} deg is outside the joint "
                             f"limits [{math.degrees(lim.lo):.1f}, {math.degrees(lim.hi):.1f}] deg")
    materials = {k: v.mu_per_m for k, v in spec.materials.items()}
    w = World(spec.name, solids, materials, sources, start, spec.floor.material,
              collision_band=robot_collision_band(desc), source_file=path)
    hit = w.collides(robot_outline(desc, start.x, start.y, start.theta, *start.legs))
    if hit:
        raise WorldError(f"{path}: field 'robot': the robot's outline at its start pose hits {', '.join(hit)}")
    return w
