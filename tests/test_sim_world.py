"""The simulated facility: the default world, its port, plan-view collisions, and bad world files."""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import shapely
import trimesh

from robot_agent.sim import world_builder
from robot_agent.sim.world import (
    DEFAULT_WORLD,
    WorldError,
    load_world,
    resolve_world_path,
    robot_outline,
    section,
)
from robot_agent.sim.world_builder import LAYOUT

CELL = DEFAULT_WORLD.parent


def rect(x0: float, x1: float, y0: float, y1: float) -> shapely.Polygon:
    return shapely.box(x0, y0, x1, y1)


def port_rect(width: float) -> shapely.Polygon:
    """A rectangle through the whole port wall (and beyond), centred on the port."""
    x0, x1 = LAYOUT.wall_x
    return rect(x0 - 0.3, x1 + 0.3, LAYOUT.port_y - width / 2, LAYOUT.port_y + width / 2)


# --------------------------------------------------------------------------- the default world


def test_default_world_loads(world):
    assert world.name == "cell"
    names = {s.name for s in world.solids}
    assert {"port_wall", "cell_ceiling", "plinth", "lead_shield"} <= names
    assert any(n.startswith("drum") for n in names) and any(n.startswith("pipe") for n in names)
    assert len(world.sources) == 2
    for src in world.sources:
        assert src.isotope == "Cs-137" and 1e8 <= src.activity_bq <= 1e9
    assert world.materials == pytest.approx({"concrete": 17.8, "steel": 57.0, "lead": 123.0, "water": 8.6})
    assert resolve_world_path("cell") == DEFAULT_WORLD
    assert resolve_world_path(CELL) == DEFAULT_WORLD


def test_default_world_files_are_small_and_reproducible(tmp_path):
    total = sum(p.stat().st_size for p in CELL.iterdir())
    assert total < 2 * 1024 * 1024
    world_builder.build(tmp_path)
    built = sorted(p.name for p in tmp_path.iterdir())
    assert built == sorted(p.name for p in CELL.iterdir())
    for name in built:  # the committed files are what the builder makes
        assert (tmp_path / name).read_bytes() == (CELL / name).read_bytes(), name


def test_every_solid_is_closed(world):
    for s in world.solids:
        assert s.mesh.is_watertight and s.mesh.is_winding_consistent, s.name
        assert s.mesh.volume > 0, s.name


def test_port_wall_is_a_watertight_slab_with_a_round_hole(world):
    wall = world.solid("port_wall").mesh
    assert wall.is_watertight and wall.euler_number == 0  # a closed surface with one hole: genus 1
    (x0, y0, z0), (x1, y1, z1) = wall.bounds
    assert (x1 - x0) == pytest.approx(0.5, abs=1e-6) and z0 == pytest.approx(0.0, abs=1e-7)
    r, n = LAYOUT.port_radius, LAYOUT.port_segments
    assert 2 * r == pytest.approx(0.150)
    hole_area = 0.5 * n * r**2 * math.sin(2 * math.pi / n)  # a regular n-gon inscribed in the circle
    expected = ((y1 - y0) * (z1 - z0) - hole_area) * (x1 - x0)
    assert wall.volume == pytest.approx(expected, rel=1e-5)


def test_port_is_150_mm_wide_at_its_centre_height(world):
    x0, x1 = LAYOUT.wall_x
    zc = LAYOUT.port_centre_z
    wall = world.obstacles_2d(zc, zc)["port_wall"]
    probe = shapely.LineString([((x0 + x1) / 2, -1.0), ((x0 + x1) / 2, 1.0)])
    gap = shapely.LineString(probe.coords).difference(wall)
    (lo, hi), = [(min(c[1] for c in g.coords), max(c[1] for c in g.coords)) for g in shapely.get_parts(gap)]
    # vertices at +-(180/n) deg from the horizontal: the widest chord of the inscribed polygon
    expected = 2 * LAYOUT.port_radius * math.cos(math.pi / LAYOUT.port_segments)
    assert hi - lo == pytest.approx(expected, abs=1e-6)
    assert expected == pytest.approx(0.150, abs=0.5e-3)


def test_port_in_plan_view_at_robot_height(world):
    assert world.collides([port_rect(0.123)]) == []
    assert world.collides([port_rect(0.2)]) == ["port_wall"]
    x0, x1 = LAYOUT.wall_x
    assert world.collides([rect(x0 + 0.1, x1 - 0.1, 1.0, 1.1)]) == ["port_wall"]
    # corner arrays work as well as shapely polygons
    assert world.collides([np.array([[0.1, 1.0], [0.4, 1.0], [0.4, 1.1], [0.1, 1.1]])]) == ["port_wall"]


def test_robot_fits_the_port_straight_but_not_in_the_u(world, desc):
    xc = sum(LAYOUT.wall_x) / 2
    straight = robot_outline(desc, xc, LAYOUT.port_y, 0.0, math.pi / 2, -math.pi / 2)
    assert world.collides(straight) == []
    u_shape = robot_outline(desc, xc, LAYOUT.port_y, 0.0, 0.0, 0.0)
    assert world.collides(u_shape) == ["port_wall"]
    # the straight robot turned across the port hits the wall
    line_up = robot_outline(desc, xc, LAYOUT.port_y, math.pi / 2, math.pi / 2, -math.pi / 2)
    assert world.collides(line_up) == ["port_wall"]


def test_slices_hold_the_round_port_at_every_height(world):
    """World.slices: sections at many heights side by side; at each, the port is the chord gap."""
    heights = (0.005, 0.04, LAYOUT.port_centre_z, 0.13, 0.149)
    slices = world.slices(heights)
    assert world.slices(list(heights)) is slices  # built once
    x0, x1 = LAYOUT.wall_x
    r = LAYOUT.port_radius
    for k, z in enumerate(heights):
        dx = float(slices.shifted(np.array([k]))[0])
        chord = 2 * math.sqrt(r * r - (z - r) ** 2)
        inside = shapely.box(x0 + dx, -0.45 * chord, x1 + dx, 0.45 * chord)
        across = shapely.box(x0 + dx, -0.55 * chord, x1 + dx, 0.55 * chord)
        assert slices.hits(np.array([inside]))[1].tolist() == [], z
        assert set(slices.hits(np.array([across]))[1]) == {"port_wall"}, z  # both sides of the port
        # a shape in its own slice meets nothing of its neighbours'
        assert slices.hits(np.array([shapely.box(x0 + dx, 1.0, x1 + dx, 1.1)]))[1].tolist() == ["port_wall"]
    assert slices.stride > 2 * (world.bounds[1, 0] - world.bounds[0, 0])


def test_start_has_a_metre_of_clearance(world, desc):
    s = world.start
    assert s.legs == (0.0, 0.0)
    polys = robot_outline(desc, s.x, s.y, s.theta, *s.legs)
    assert world.collides(polys) == []
    # everything from ankle height to well above the robot, not only the collision band
    assert world.clearance(polys, band=(0.005, 1.0)) >= 1.0
    # the outline itself, independently: the U's extent in y is from -tube/2 to l3 + wheel_width/2
    g = desc.geometry
    ys = np.vstack([np.asarray(p.exterior.coords) for p in polys])[:, 1]
    assert ys.min() == pytest.approx(s.y - g.tube_width / 2)
    assert ys.max() == pytest.approx(s.y + g.l3 + g.wheel_width / 2)


def test_solids_do_not_overlap(world):
    heights = np.arange(0.05, LAYOUT.height + LAYOUT.ceiling_thickness, 0.1)
    for z in heights:
        cuts = [(s.name, section(s.mesh, float(z))) for s in world.solids]
        cuts = [(n, c) for n, c in cuts if not c.is_empty]
        for i, (na, a) in enumerate(cuts):
            for nb, b in cuts[i + 1:]:
                assert a.intersection(b).area < 1e-9, (na, nb, z)


def test_section_of_a_hollow_square_has_its_hole():
    outer = trimesh.creation.box(extents=(2, 2, 1))
    inner = trimesh.creation.box(extents=(1, 1, 2))
    # a tube: the outer box's surface and the inner box's, the inner one turned inside out
    inner_shell = trimesh.Trimesh(inner.vertices * [1, 1, 0.25], inner.faces[:, ::-1], process=False)
    tube = trimesh.util.concatenate([outer, inner_shell])
    sec = section(tube, 0.1)
    assert sec.area == pytest.approx(4 - 1)
    assert not sec.contains(shapely.Point(0, 0))


def test_collides_is_fast_enough_for_100_hz(world, desc):
    s = world.start
    polys = robot_outline(desc, s.x, s.y, s.theta, *s.legs)
    world.collides(polys)
    n = 200
    t0 = time.perf_counter()
    for _ in range(n):
        world.collides(polys)
    per_call = (time.perf_counter() - t0) / n
    assert per_call < 2e-3  # a 100 Hz loop has 10 ms; leave it most of them


# --------------------------------------------------------------------------- user worlds and bad files


WORLD_TEXT = """
name = "test"
[floor]
material = "concrete"
[materials.concrete]
mu_per_m = 17.8
[materials.lead]
mu_per_m = 123.0
[[solids]]
name = "block"
mesh = "block.{ext}"
material = "lead"
[[sources]]
name = "s1"
position = [2.0, 0.0, 0.2]
activity_bq = 1.0e8
[robot]
x = -2.0
y = 0.0
theta_deg = 0.0
legs_deg = [0.0, 0.0]
"""


def make_world(tmp_path: Path, text: str = WORLD_TEXT, ext: str = "ply") -> Path:
    block = trimesh.creation.box(extents=(0.2, 0.4, 0.5),
                                 transform=trimesh.transformations.translation_matrix((1.0, 0.0, 0.25)))
    data = block.export(file_type=ext)
    (tmp_path / f"block.{ext}").write_bytes(data.encode() if isinstance(data, str) else data)
    path = tmp_path / "world.toml"
    path.write_text(text.replace("{ext}", ext))
    return path


@pytest.mark.parametrize("ext", ["ply", "obj", "stl"])
def test_user_world_in_each_mesh_format(tmp_path, desc, ext):
    w = load_world(make_world(tmp_path, ext=ext), desc)
    assert [s.name for s in w.solids] == ["block"]
    assert w.solid("block").mesh.volume == pytest.approx(0.2 * 0.4 * 0.5)
    assert w.collides([rect(0.95, 1.05, -0.1, 0.1)]) == ["block"]
    assert w.collides([rect(1.15, 1.25, -0.1, 0.1)]) == []
    assert load_world(tmp_path, desc).name == "test"  # the folder works too


def expect_error(tmp_path: Path, desc, text: str, *needles: str) -> str:
    path = make_world(tmp_path, text)
    with pytest.raises(WorldError) as info:
        load_world(path, desc)
    msg = str(info.value)
    assert "\n" not in msg
    assert str(path) in msg
    for needle in needles:
        assert needle in msg, msg
    return msg


def test_negative_activity_is_refused(tmp_path, desc):
    expect_error(tmp_path, desc, WORLD_TEXT.replace("activity_bq = 1.0e8", "activity_bq = -5.0"),
                 "sources[0].activity_bq", "'s1'")


def test_negative_attenuation_is_refused(tmp_path, desc):
    expect_error(tmp_path, desc, WORLD_TEXT.replace("mu_per_m = 123.0", "mu_per_m = 0.0"), "materials.lead.mu_per_m")


def test_unknown_key_is_refused(tmp_path, desc):
    expect_error(tmp_path, desc, WORLD_TEXT.replace("activity_bq = 1.0e8", "activity_bq = 1.0e8\nactivty = 3"),
                 "sources[0].activty", "Extra inputs")
    expect_error(tmp_path, desc, WORLD_TEXT + "\n[lights]\non = true\n", "'lights'")


def test_missing_mesh_file_is_named(tmp_path, desc):
    msg = expect_error(tmp_path, desc, WORLD_TEXT.replace('mesh = "block.{ext}"', 'mesh = "nowhere.ply"'),
                       "solids[0].mesh", "'block'", "not found")
    assert "nowhere.ply" in msg


def test_unknown_material_is_refused(tmp_path, desc):
    expect_error(tmp_path, desc, WORLD_TEXT.replace('material = "lead"', 'material = "unobtainium"'),
                 "solids[0].material", "unobtainium")


def test_open_mesh_is_refused(tmp_path, desc):
    path = make_world(tmp_path)
    open_box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    open_box = trimesh.Trimesh(open_box.vertices, open_box.faces[:-2])
    (tmp_path / "block.ply").write_bytes(open_box.export(file_type="ply"))
    with pytest.raises(WorldError, match=r"solids\[0\]\.mesh.*not closed"):
        load_world(path, desc)


def test_start_inside_a_solid_is_refused(tmp_path, desc):
    expect_error(tmp_path, desc, WORLD_TEXT.replace("x = -2.0", "x = 1.0"), "'robot'", "block")


def test_start_legs_outside_limits_are_refused(tmp_path, desc):
    expect_error(tmp_path, desc, WORLD_TEXT.replace("legs_deg = [0.0, 0.0]", "legs_deg = [0.0, 45.0]"),
                 "robot.legs_deg[1]")


def test_missing_field_and_bad_toml(tmp_path, desc):
    expect_error(tmp_path, desc, WORLD_TEXT.replace('[floor]\nmaterial = "concrete"\n', ""), "'floor'",
                 "Field required")
    expect_error(tmp_path, desc, WORLD_TEXT.replace('name = "test"', 'name = "test"\nname = "again"'), "not valid TOML")


def test_missing_world_file(tmp_path, desc):
    with pytest.raises(WorldError, match="cannot read world file"):
        load_world(tmp_path / "none" / "world.toml", desc)


def test_copied_default_world_loads_from_elsewhere(tmp_path, desc):
    dest = tmp_path / "mycell"
    shutil.copytree(CELL, dest)
    w = load_world(dest / "world.toml", desc)
    assert len(w.solids) == len(load_world(desc=desc).solids)
