"""The port finder (robot_agent.model.port_finder): synthetic scans of a wall with a port, and the
simulator's ray-cast scans of the default world from several poses, against the true port axis."""

from __future__ import annotations

import math

import numpy as np
import pytest
from port_scenes import PortScene, chord_at_lidar, scene_scan

from robot_agent.model import frames
from robot_agent.model.port_finder import PlanarScan, PortAxis, PortSpec, find_port, observe_tunnel
from robot_agent.sim.lidar import LidarModel
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world_builder import LAYOUT

DEG = math.pi / 180
U = (0.0, 0.0)
L = (0.0, -90 * DEG)


@pytest.fixture(scope="module")
def spec(desc):
    return PortSpec.from_description(desc)


def pose(x, y, theta_deg, legs=U):
    return np.array([x, y, theta_deg * DEG, *legs])


def axis_error(axis: PortAxis, centre, yaw) -> tuple[float, float, float]:
    """(across the true axis, along it, direction) errors in m, m, rad."""
    truth = PortAxis(np.array(centre, dtype=float), np.array([math.cos(yaw), math.sin(yaw)]))
    along, across = truth.frame(axis.point)
    return float(across), float(along), abs(math.remainder(axis.yaw - yaw, math.tau))


def test_chord_of_the_round_port(spec, desc):
    r = spec.diameter / 2
    assert spec.diameter == pytest.approx(0.150)
    assert spec.chord(r) == pytest.approx(spec.diameter)  # at the port's centre height: its diameter
    assert spec.chord(0.0) == 0.0 and spec.chord(spec.diameter + 0.01) == 0.0
    h = desc.geometry.wheel_radius + desc.sensors.lidar_front.offset[2]  # the front LiDAR's height
    assert chord_at_lidar(desc) == pytest.approx(2 * math.sqrt(r * r - (h - r) ** 2))


@pytest.mark.parametrize(
    ("scene", "x"),
    [
        (PortScene(), pose(-1.75, 0.0, 0.0)),  # the demo's start, the LiDAR on the U's front leg
        (PortScene(centre=(0.0, 0.12)), pose(-1.2, -0.2, 10.0)),
        (PortScene(centre=(1.0, 0.5), yaw=25 * DEG), pose(0.0, 0.0, 15.0)),
        (PortScene(), pose(-0.757, 0.004, -1.5, L)),  # head on from the folded front leg
    ],
    ids=["start", "offset", "wall-at-25-deg", "head-on"],
)
def test_finds_the_port_in_synthetic_scans(desc, spec, scene, x):
    scene = PortScene(centre=scene.centre, yaw=scene.yaw, chord=chord_at_lidar(desc))
    f = find_port(scene_scan(desc, scene, x), spec)
    assert f.found, f.reason
    across, along, turn = axis_error(f.axis, scene.centre, scene.yaw)
    assert abs(across) < 1e-3 and abs(along) < 1e-3 and turn < 0.05 * DEG
    # with both sides seen the width is theirs; with one, the far edge is the gap's (a beam apart)
    assert f.width == pytest.approx(scene.chord, abs=(1e-3 if f.sides == 2 else 0.1 * scene.chord))
    assert f.sides >= 1 and 0.5 < f.confidence <= 1.0


def test_noisy_synthetic_scans_stay_within_millimetres(desc, spec):
    scene = PortScene(chord=chord_at_lidar(desc))
    rng = np.random.default_rng(3)
    for x, tol in ((pose(-1.75, 0.0, 0.0), 0.008), (pose(-0.757, 0.0, 0.0, L), 0.001)):
        errs = []
        for _ in range(10):
            f = find_port(scene_scan(desc, scene, x, rng), spec)
            assert f.found, f.reason
            errs.append(axis_error(f.axis, scene.centre, scene.yaw))
        errs = np.array(errs)
        assert np.abs(errs[:, 0]).max() < tol and np.abs(errs[:, 1]).max() < 0.005
        assert errs[:, 2].max() < 0.2 * DEG


def test_a_dropout_is_not_a_gap(desc, spec):
    scene = PortScene(chord=chord_at_lidar(desc), has_port=False)
    x = pose(-1.0, 0.0, 0.0)
    scan = scene_scan(desc, scene, x)
    ahead = int(np.argmax(scan.directions @ np.array([1.0, 0.0])))
    f = find_port(scene_scan(desc, scene, x, dropouts=(ahead,)), spec)
    assert not f.found and f.reason == "no gap in the wall in front"


@pytest.mark.parametrize(
    ("scene", "reason"),
    [
        (PortScene(has_port=False), "no gap in the wall in front"),
        (PortScene(gap_width=0.6), "gaps of 60"),
        (PortScene(back=1e3, half_length=0.01, has_port=False), "no wall in front"),
    ],
    ids=["no gap", "a doorway", "no wall"],
)
def test_says_why_there_is_no_port(desc, spec, scene, reason):
    f = find_port(scene_scan(desc, scene, pose(-1.0, 0.0, 0.0)), spec)
    assert not f.found and f.axis is None and f.confidence == 0.0
    assert f.reason.startswith(reason)
    if scene.gap_width:
        assert f.reason.endswith("mm in the wall; the port is 69 mm wide at the LiDAR's height")


def test_a_scan_above_the_port_cannot_see_it(desc):
    high = PlanarScan(np.zeros(2), np.array([[1.0, 0.0]]), np.array([1.0]), 0.2, 0.0)
    f = find_port(high, PortSpec.from_description(desc))
    assert not f.found and "passes above a 150 mm port" in f.reason


# --------------------------------------------------------------------------- the simulated world


@pytest.fixture(scope="module")
def lidar(desc, world):
    return LidarModel(desc.sensors.lidar_front, Raycaster(world), np.random.default_rng(11))


def world_scan(desc, lidar, x) -> PlanarScan:
    mount = frames.front_lidar_in_base(desc, float(x[4]))
    ranges = lidar.scan(frames.base_in_odom(desc, *x[:3]) @ mount)
    return PlanarScan.from_laser(desc, ranges, lidar.angle_min, lidar.angle_increment, mount, tuple(x[:3]))


@pytest.mark.parametrize(
    ("x", "each", "mean"),
    [
        (pose(-1.75, 0.0, 0.0), 0.006, 0.002),  # the default world's start
        (pose(-1.75, 0.3, 12.0), 0.008, 0.003),
        (pose(-1.3, -0.35, -15.0), 0.006, 0.002),
        (pose(-2.4, 0.1, 4.0), 0.010, 0.004),
        (pose(-0.757, 0.0, 0.0, L), 0.001, 0.0005),  # head on, after the fold
        (pose(-0.8, -0.01, 2.0, L), 0.001, 0.0005),
    ],
    ids=["start", "left-yawed", "right-yawed", "far", "folded", "folded-off-axis"],
)
def test_finds_the_worlds_port_axis(desc, spec, lidar, x, each, mean):
    """Within a few millimetres of the world's port axis (on y = 0 along +x, the face at x = 0),
    from several poses of the robot roughly facing it."""
    errs = []
    for _ in range(10):
        f = find_port(world_scan(desc, lidar, x), spec)
        assert f.found, f.reason
        errs.append(axis_error(f.axis, (LAYOUT.wall_x[0], LAYOUT.port_y), 0.0))
    errs = np.array(errs)
    assert np.abs(errs[:, 0]).max() < each, errs[:, 0]
    assert abs(errs[:, 0].mean()) < mean
    assert np.abs(errs[:, 1]).max() < 0.005  # on the wall's face
    assert errs[:, 2].max() < 0.15 * DEG


def test_reads_the_channel_from_its_mouth(desc, spec, lidar):
    """From the straight line with the front leg at the port's mouth: the channel's middle, and how
    far its sides run (the 0.5 m wall's far face)."""
    x = np.array([-0.55, 0.0, 0.0, 90 * DEG, -90 * DEG])  # the front leg's end 0.1 m into the port
    truth = PortAxis(np.array([LAYOUT.wall_x[0], LAYOUT.port_y]), np.array([1.0, 0.0]))
    views = [observe_tunnel(world_scan(desc, lidar, x), truth, spec) for _ in range(5)]
    for v in views:
        assert v.offset is not None and abs(v.offset) < 3 * v.offset_sigma + 2e-4 and abs(v.turn) < 3 * v.turn_sigma
        assert v.offset_sigma < 1e-3 and v.turn_sigma < 0.2 * DEG
        assert v.far is not None and LAYOUT.wall_x[1] - 0.1 < v.far < LAYOUT.wall_x[1] + 0.05
    # an axis 3 mm to the left and turned 0.3 deg: the channel is 3 mm right of it, turned back
    moved = truth.shifted(0.003, 0.3 * DEG)
    v = observe_tunnel(world_scan(desc, lidar, x), moved, spec)
    assert v.offset == pytest.approx(-0.003, abs=1.5e-3) and v.turn == pytest.approx(-0.3 * DEG, abs=0.3 * DEG)
    # from a LiDAR gone on out of the far end the sides are a few returns seen edge on, worth little
    out = observe_tunnel(world_scan(desc, lidar, np.array([0.3, 0.0, 0.0, 90 * DEG, -90 * DEG])), truth, spec)
    assert out.side_points < views[0].side_points / 4
    assert out.offset is None or out.turn_sigma > 1.5 * max(v.turn_sigma for v in views)
