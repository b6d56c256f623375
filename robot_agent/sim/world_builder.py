"""Generate the default world ``assets/worlds/cell/``: the Sellafield-style sealed cell.

Run ``python -m robot_agent.sim.world_builder [--out DIR]`` to (re)write the mesh files and
``world.toml``. The output is deterministic, so regenerating leaves the committed files unchanged
(tests/test_sim_world.py checks this).

Layout (F_I, metres; x towards the cell, z up, the floor at z = 0):

- outer area x in [-3.5, 0], y in [-2, 2] with walls on three sides; the robot starts at
  (-1.75, 0), facing +x, in the U (legs 0, 0);
- the port wall, 0.5 m of concrete at x in [0, 0.5], with one round port of 150 mm diameter on
  y = 0, its bottom at the floor (centre z = 0.075);
- the cell x in [0.5, 4.5], y in [-2, 2], 2.5 m high: outer walls, a ceiling, a concrete plinth,
  drums, boxes, pipework along the walls, and two Cs-137 sources: one on the plinth in the open,
  one behind a 25 mm lead shield, seen attenuated from the port.

The port wall is built here as a mesh: the ring between the wall's rectangle and a 48-gon is
triangulated column by column on both faces, then the tunnel and the slab's sides are added, each
triangle wound outwards. The polygon's vertices are on the circle and rotated half a step so that
no vertex lies at the bottom: the lowest edge is 0.16 mm above the floor, leaving the slab a
(thin) closed ring of material, so the mesh is a proper closed solid of genus one.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from robot_agent.sim.world import WORLDS_DIR

DEFAULT_OUT = WORLDS_DIR / "cell"


@dataclass(frozen=True)
class CellLayout:
    """The numbers of the default world (facility geometry, not robot geometry)."""

    wall_x: tuple[float, float] = (0.0, 0.5)  # the port wall's faces
    half_width: float = 2.0  # inner half-width of the outer area and of the cell (y)
    outer_wall_thickness: float = 0.3
    height: float = 2.5  # walls; the cell's ceiling sits on top
    ceiling_thickness: float = 0.3
    outer_x: float = -3.5  # the outer area's back wall (inner face)
    cell_x: float = 4.5  # the cell's back wall (inner face)
    port_y: float = 0.0
    port_radius: float = 0.075  # 150 mm diameter
    port_segments: int = 48
    start: tuple[float, float, float] = (-1.75, 0.0, 0.0)  # x, y, theta_deg
    start_legs_deg: tuple[float, float] = (0.0, 0.0)

    @property
    def port_centre_z(self) -> float:
        return self.port_radius  # the port's bottom is at the floor


LAYOUT = CellLayout()

MATERIALS = {  # linear attenuation coefficients at 662 keV, 1/m (mass coefficient x density)
    "concrete": (17.8, "ordinary concrete, 2.3 g/cm3"),
    "steel": (57.0, "carbon steel, 7.8 g/cm3"),
    "lead": (123.0, "lead, 11.3 g/cm3"),
    "water": (8.6, "water; stands in for drum contents of about 1 g/cm3"),
}

SOURCES = (  # name, position, activity (Bq), note
    ("cs137_plinth", (3.5, -1.3, 0.40), 4.0e8, "in a pot on the plinth, in the open"),
    ("cs137_shielded", (2.8, 1.2, 0.15), 1.0e9, "on the floor behind the lead shield (seen through it from the port)"),
)


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> trimesh.Trimesh:
    """An axis-aligned box between two corners."""
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    centre = trimesh.transformations.translation_matrix((lo_a + hi_a) / 2)
    return trimesh.creation.box(extents=hi_a - lo_a, transform=centre)


def cylinder(
    p0: tuple[float, float, float], p1: tuple[float, float, float], radius: float, sections: int = 24
) -> trimesh.Trimesh:
    """A closed cylinder from p0 to p1 (axis anywhere)."""
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], dtype=float), sections=sections)


def _oriented(tris: list[tuple[int, int, int]], outward: list[np.ndarray], v: np.ndarray) -> list[tuple[int, int, int]]:
    out = []
    for (a, b, c), n in zip(tris, outward):
        normal = np.cross(v[b] - v[a], v[c] - v[a])
        out.append((a, b, c) if normal @ n > 0 else (a, c, b))
    return out


def slab_with_round_port(
    x0: float, x1: float, y0: float, y1: float, height: float,
    port_y: float, port_z: float, radius: float, segments: int,
) -> trimesh.Trimesh:
    """A slab x0..x1 (thickness), y0..y1, z 0..height with a round tunnel along x.

    Face coordinates (u, v) = (y, z). The polygon's vertices are at angles
    -90 deg + (k + 1/2) * 360/segments, so they pair up as (lower, upper) at the same u: the face is
    cut into vertical columns at those u, a quad below and a quad above the hole in each column, and
    a fan on each side of the hole.
    """
    if segments % 4:
        raise ValueError("segments must be a multiple of 4")
    if not (y0 < port_y - radius and port_y + radius < y1 and port_z + radius < height and port_z - radius >= 0):
        raise ValueError("the port must lie inside the slab")
    step = 2 * math.pi / segments
    ang = -math.pi / 2 + step * (np.arange(segments) + 0.5)
    circle = np.stack([port_y + radius * np.cos(ang), port_z + radius * np.sin(ang)], axis=1)  # (n, 2)
    lower = [k for k in range(segments) if circle[k, 1] < port_z]
    lower.sort(key=lambda k: circle[k, 0])
    # the upper partner of lower vertex k has the mirrored angle -ang_k = ang_(n/2 - 1 - k)
    upper = [(segments // 2 - 1 - k) % segments for k in lower]
    cols = [float(circle[k, 0]) for k in lower]
    n_c = len(cols)

    pts2: list[tuple[float, float]] = [tuple(p) for p in circle]  # 0..n-1: the hole
    bottom = [len(pts2) + i for i in range(n_c + 2)]  # y0, cols..., y1 at v = 0
    pts2 += [(y0, 0.0)] + [(u, 0.0) for u in cols] + [(y1, 0.0)]
    top = [len(pts2) + i for i in range(n_c + 2)]
    pts2 += [(y0, height)] + [(u, height) for u in cols] + [(y1, height)]

    face: list[tuple[int, int, int]] = []
    # left of the hole: fan from the bottom-left corner over B, lower_0, upper_0, E, top-left
    a = bottom[0]
    fan = [bottom[1], lower[0], upper[0], top[1], top[0]]
    face += [(a, fan[i], fan[i + 1]) for i in range(len(fan) - 1)]
    # right of the hole: fan from the bottom-right corner
    a = bottom[-1]
    fan = [top[-1], top[-2], upper[-1], lower[-1], bottom[-2]]
    face += [(a, fan[i], fan[i + 1]) for i in range(len(fan) - 1)]
    for i in range(n_c - 1):  # the columns under and over the hole
        b0, b1, l0, l1 = bottom[i + 1], bottom[i + 2], lower[i], lower[i + 1]
        face += [(b0, b1, l1), (b0, l1, l0)]
        t0, t1, h0, h1 = top[i + 1], top[i + 2], upper[i], upper[i + 1]
        face += [(h0, h1, t1), (h0, t1, t0)]

    n2 = len(pts2)
    uv = np.array(pts2)
    verts = np.vstack([
        np.column_stack([np.full(n2, x0), uv]),  # front face x = x0
        np.column_stack([np.full(n2, x1), uv]),  # back face x = x1
    ])

    def back(i: int) -> int:
        return i + n2

    tris: list[tuple[int, int, int]] = []
    outward: list[np.ndarray] = []

    def add(t: tuple[int, int, int], n: np.ndarray) -> None:
        tris.append(t)
        outward.append(n)

    for t in face:
        add(t, np.array([-1.0, 0, 0]))
        add((back(t[0]), back(t[1]), back(t[2])), np.array([1.0, 0, 0]))

    def quad(p: int, q: int, n: np.ndarray) -> None:  # the side quad between front edge p-q and its back copy
        add((p, q, back(q)), n)
        add((p, back(q), back(p)), n)

    for i in range(len(bottom) - 1):
        quad(bottom[i], bottom[i + 1], np.array([0, 0, -1.0]))
        quad(top[i], top[i + 1], np.array([0, 0, 1.0]))
    quad(bottom[0], top[0], np.array([0, -1.0, 0]))
    quad(bottom[-1], top[-1], np.array([0, 1.0, 0]))
    for k in range(segments):  # the tunnel: its surface faces the axis
        k1 = (k + 1) % segments
        mid = (circle[k] + circle[k1]) / 2
        quad(k, k1, np.array([0.0, port_y - mid[0], port_z - mid[1]]))

    faces = _oriented(tris, outward, verts)
    return trimesh.Trimesh(vertices=verts, faces=np.array(faces), process=False)


def cell_solids(layout: CellLayout = LAYOUT) -> list[tuple[str, str, trimesh.Trimesh]]:
    """(name, material, mesh) of every solid of the default world."""
    L = layout
    hw, t, h = L.half_width, L.outer_wall_thickness, L.height
    wx0, wx1 = L.wall_x
    out: list[tuple[str, str, trimesh.Trimesh]] = []

    def add(name: str, material: str, mesh: trimesh.Trimesh) -> None:
        out.append((name, material, mesh))

    add("port_wall", "concrete", slab_with_round_port(wx0, wx1, -hw - t, hw + t, h, L.port_y, L.port_centre_z,
                                                      L.port_radius, L.port_segments))
    # the outer area: walls on three sides (the port wall is the fourth)
    add("outer_wall_north", "concrete", box((L.outer_x - t, hw, 0), (wx0, hw + t, h)))
    add("outer_wall_south", "concrete", box((L.outer_x - t, -hw - t, 0), (wx0, -hw, h)))
    add("outer_wall_west", "concrete", box((L.outer_x - t, -hw, 0), (L.outer_x, hw, h)))
    # the cell's shell
    add("cell_wall_north", "concrete", box((wx1, hw, 0), (L.cell_x + t, hw + t, h)))
    add("cell_wall_south", "concrete", box((wx1, -hw - t, 0), (L.cell_x + t, -hw, h)))
    add("cell_wall_east", "concrete", box((L.cell_x, -hw, 0), (L.cell_x + t, hw, h)))
    add("cell_ceiling", "concrete", box((wx1, -hw - t, h), (L.cell_x + t, hw + t, h + L.ceiling_thickness)))
    # inside the cell
    add("plinth", "concrete", box((3.3, -1.7, 0), (4.1, -0.9, 0.35)))
    add("lead_shield", "lead", box((2.3, 0.8, 0), (2.325, 1.6, 0.6)))
    add("drum_1", "water", cylinder((1.6, -1.4, 0), (1.6, -1.4, 0.88), 0.29))
    add("drum_2", "water", cylinder((2.3, -1.55, 0), (2.3, -1.55, 0.88), 0.29))
    add("drum_3", "water", cylinder((4.0, 1.4, 0), (4.0, 1.4, 0.88), 0.29))
    add("box_concrete", "concrete", box((1.1, 0.9, 0), (1.7, 1.5, 0.6)))
    add("box_steel", "steel", box((3.4, 0.2, 0), (3.9, 0.7, 0.5)))
    add("pipe_north_low", "steel", cylinder((0.6, 1.88, 1.0), (4.4, 1.88, 1.0), 0.05))
    add("pipe_north_high", "steel", cylinder((0.6, 1.85, 1.4), (4.4, 1.85, 1.4), 0.08))
    add("pipe_east", "steel", cylinder((4.38, -1.9, 0.7), (4.38, 1.9, 0.7), 0.06))
    add("pipe_riser", "steel", cylinder((4.2, -1.85, 0.0), (4.2, -1.85, h), 0.05))
    return out


def _fmt(x: float) -> str:
    return repr(float(x))


def world_toml(layout: CellLayout, solids: list[tuple[str, str, trimesh.Trimesh]]) -> str:
    L = layout
    lines = [
        "# The default MIRRAX world: an outer area, a 0.5 m concrete wall with one 150 mm round port at",
        "# the floor, and a sealed cell with clutter, pipework, a plinth and two Cs-137 sources.",
        "# Generated by `python -m robot_agent.sim.world_builder`; edit the builder, not this file.",
        "# Frame F_I: x towards the cell, z up, metres; the floor is at z = 0.",
        "",
        'name = "cell"',
        'description = "Sellafield-style sealed cell entered through a 150 mm port"',
        "",
        "[floor]",
        'material = "concrete"',
        "",
        "# Linear attenuation coefficients mu at 662 keV (Cs-137), 1/m.",
    ]
    for name, (mu, note) in MATERIALS.items():
        lines += [f"[materials.{name}]", f"mu_per_m = {_fmt(mu)}   # {note}"]
    lines += [
        "",
        "# Where the robot starts: pose in F_I (theta in deg) and the leg angles (phi_1, phi_2) in deg.",
        "[robot]",
        f"x = {_fmt(L.start[0])}",
        f"y = {_fmt(L.start[1])}",
        f"theta_deg = {_fmt(L.start[2])}",
        f"legs_deg = [{_fmt(L.start_legs_deg[0])}, {_fmt(L.start_legs_deg[1])}]",
    ]
    for name, material, _ in solids:
        lines += ["", "[[solids]]", f'name = "{name}"', f'mesh = "{name}.ply"', f'material = "{material}"']
    for name, pos, activity, note in SOURCES:
        lines += [
            "",
            f"[[sources]]   # {note}",
            f'name = "{name}"',
            'isotope = "Cs-137"',
            f"position = [{', '.join(_fmt(p) for p in pos)}]",
            f"activity_bq = {activity:.3e}",
        ]
    return "\n".join(lines) + "\n"


def build(out: Path = DEFAULT_OUT, layout: CellLayout = LAYOUT) -> list[Path]:
    """Write the default world's meshes (ASCII PLY) and world.toml into ``out``; return the files."""
    out.mkdir(parents=True, exist_ok=True)
    solids = cell_solids(layout)
    written = []
    for name, _, mesh in solids:
        if not mesh.is_watertight:
            raise RuntimeError(f"generated mesh {name} is not watertight")
        p = out / f"{name}.ply"
        p.write_bytes(mesh.export(file_type="ply", encoding="ascii"))
        written.append(p)
    p = out / "world.toml"
    p.write_text(world_toml(layout, solids))
    written.append(p)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m robot_agent.sim.world_builder",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    args = parser.parse_args(argv)
    files = build(args.out)
    total = sum(f.stat().st_size for f in files)
    print(f"wrote {len(files)} files ({total / 1024:.0f} KiB) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
