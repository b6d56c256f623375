"""Ground-station data layer: pose interpolation, scan points, the chunked voxel map, colours.

Expected numbers are derived here by hand or by an independent computation (np.unique of
floor(p / s), hand geometry of a wall), never by calling the code under test twice.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from groundstation.mapping import colour
from groundstation.mapping.colour import gamma_colour_scale, height_colours, log_colours
from groundstation.mapping.poses import PoseBuffer
from groundstation.mapping.scans import scan_points
from groundstation.mapping.voxels import VoxelMap
from robot_agent.model import frames


def angle_diff(a: float, b: float) -> float:
    return (a - b + math.pi) % (2 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------------
# PoseBuffer


def test_pose_midpoint_is_linear_in_xy_and_theta(desc):
    pb = PoseBuffer(desc)
    pb.add_odom(10.00, 1.0, -2.0, 0.2)
    pb.add_odom(10.02, 1.1, -2.4, 0.4)
    x, y, th = pb.pose2d_at(10.01)
    assert (x, y, th) == pytest.approx((1.05, -2.2, 0.3))
    t = pb.base_at(10.005)  # a quarter of the way
    assert t[:3, 3] == pytest.approx((1.025, -2.1, desc.geometry.wheel_radius))
    assert t[:3, :3] == pytest.approx(frames.rot_z(0.25))


def test_pose_theta_interpolates_across_pi(desc):
    pb = PoseBuffer(desc)
    pb.add_odom(0.0, 0.0, 0.0, math.pi - 0.1)
    pb.add_odom(1.0, 0.0, 0.0, -math.pi + 0.3)  # 0.4 rad further on, through +-pi
    assert angle_diff(pb.pose2d_at(0.5)[2], math.pi + 0.1) == pytest.approx(0.0, abs=1e-12)
    assert angle_diff(pb.pose2d_at(0.25)[2], math.pi) == pytest.approx(0.0, abs=1e-12)
    # and the other way round
    pb2 = PoseBuffer(desc)
    pb2.add_odom(0.0, 0.0, 0.0, -math.pi + 0.1)
    pb2.add_odom(1.0, 0.0, 0.0, math.pi - 0.1)
    assert angle_diff(pb2.pose2d_at(0.5)[2], math.pi) == pytest.approx(0.0, abs=1e-12)


def test_pose_clamps_within_tolerance_and_refuses_beyond(desc):
    pb = PoseBuffer(desc)
    assert pb.base_at(0.0) is None and pb.joints_at(0.0) is None and pb.sensor_at("gamma", 0.0) is None
    pb.add_odom(5.0, 1.0, 2.0, 0.5)
    pb.add_odom(6.0, 2.0, 2.0, 0.5)
    assert pb.pose2d_at(6.05) == pytest.approx((2.0, 2.0, 0.5))
    assert pb.pose2d_at(4.95) == pytest.approx((1.0, 2.0, 0.5))
    assert pb.pose2d_at(6.2) is None
    assert pb.pose2d_at(4.8) is None
    assert pb.base_at(float("nan")) is None


def test_joints_interpolate_and_sensor_frames_compose(desc):
    pb = PoseBuffer(desc)
    pb.add_odom(0.0, 0.0, 0.0, 0.0)
    pb.add_odom(1.0, 1.0, 0.0, 0.5)
    names = ("wheel_1", "leg_1", "leg_2", "arm_lift", "pan", "tilt")
    pb.add_joints(0.0, dict(zip(names, (9.0, 0.0, 0.0, 0.2, -1.0, 0.0))))
    pb.add_joints(1.0, dict(zip(names, (3.0, 1.0, -1.0, 0.4, 1.0, 0.3))))
    j = pb.joints_at(0.5)
    assert (j.leg_1, j.leg_2, j.arm_lift, j.pan, j.tilt) == pytest.approx((0.5, -0.5, 0.3, 0.0, 0.15))
    base = frames.base_in_odom(desc, 0.5, 0.0, 0.25)
    assert pb.sensor_at("lidar_top", 0.5) == pytest.approx(base @ frames.top_lidar_in_base(desc, 0.3, 0.0, 0.15))
    assert pb.sensor_at("lidar_front", 0.5) == pytest.approx(base @ frames.front_lidar_in_base(desc, -0.5))
    assert pb.sensor_at("gamma", 0.5) == pytest.approx(base @ frames.gamma_in_base(desc, 0.3, 0.0, 0.15))
    with pytest.raises(ValueError):
        pb.sensor_at("camera", 0.5)


def test_partial_joint_states_keep_the_last_value(desc):
    pb = PoseBuffer(desc)
    pb.add_joints(0.0, {"leg_1": 1.0, "pan": 0.5})
    pb.add_joints(1.0, {"pan": 0.7})  # leg_1 left out: still 1.0
    assert pb.joints_at(1.0).leg_1 == 1.0
    assert pb.joints_at(1.0).pan == 0.7


def test_pose_buffer_memory_is_bounded_by_the_horizon(desc):
    pb = PoseBuffer(desc, horizon_s=2.0)
    rate = 50.0
    for i in range(int(30 * rate)):
        pb.add_odom(i / rate, i * 0.01, 0.0, 0.0)
    assert len(pb) <= 2.0 * rate + 2
    assert pb.base_at(0.5) is None  # long gone
    assert pb.base_at(29.0) is not None


def test_pose_out_of_order_and_restart(desc):
    pb = PoseBuffer(desc)
    pb.add_odom(0.0, 0.0, 0.0, 0.0)
    pb.add_odom(2.0, 2.0, 0.0, 0.0)
    pb.add_odom(1.0, 5.0, 0.0, 0.0)  # late, but in the horizon: slotted in
    assert pb.pose2d_at(1.5)[0] == pytest.approx(3.5)
    pb.add_odom(-100.0, 7.0, 0.0, 0.0)  # the clock restarted
    assert len(pb) == 1 and pb.pose2d_at(-100.0)[0] == 7.0


# ---------------------------------------------------------------------------------------------
# scan_points


def test_horizontal_scan_sees_a_wall_at_x_2():
    # sensor at (0.5, -0.3, 0.4) looking along +x, scanning horizontally; a wall at x = 2.
    t = frames.transform(None, (0.5, -0.3, 0.4))
    n, amin, inc = 181, -math.radians(60), math.radians(120) / 180
    a = amin + inc * np.arange(n)
    ranges = (2.0 - 0.5) / np.cos(a)
    ranges[[3, 50, 100, 170]] = [np.inf, -np.inf, np.nan, np.inf]
    p = scan_points(ranges, amin, inc, t)
    assert p.shape == (n - 4, 3) and p.dtype == np.float64
    keep = np.ones(n, bool)
    keep[[3, 50, 100, 170]] = False
    assert np.allclose(p[:, 0], 2.0)
    assert np.allclose(p[:, 1], -0.3 + 1.5 * np.tan(a[keep]))
    assert np.allclose(p[:, 2], 0.4)


def test_rotated_sensor_and_range_limits():
    # yawed +90 deg at the origin: beam 0 points along +y; a wall at y = 3.
    t = frames.transform(frames.rot_z(math.pi / 2), (1.0, 0.0, 0.0))
    a = np.array([-0.5, 0.0, 0.5])
    p = scan_points(3.0 / np.cos(a), -0.5, 0.5, t)
    assert np.allclose(p[:, 1], 3.0)
    assert np.allclose(p[:, 0], 1.0 - 3.0 * np.tan(a))  # positive beam angles turn towards -x
    assert scan_points(np.array([0.05, 1.0, 40.0]), 0.0, 0.1, t, range_min=0.1, range_max=30.0).shape == (1, 3)
    assert scan_points(np.full(5, np.inf), 0.0, 0.1, t).shape == (0, 3)


def test_top_lidar_scan_plane_is_vertical(desc):
    # The top LiDAR's beam at +90 deg points straight up (robot_agent/sim/lidar.py); the ceiling
    # at z = 2.5 is hit at range 2.5 - sensor height, and the point is at z = 2.5 above the sensor.
    base = frames.base_in_odom(desc, 1.0, 2.0, 0.3)
    t = base @ frames.top_lidar_in_base(desc, 0.0, 0.4, 0.0)
    h = 2.5 - t[2, 3]
    p = scan_points(np.array([h]), math.pi / 2, 0.01, t)
    assert p[0] == pytest.approx((t[0, 3], t[1, 3], 2.5))
    # and the beam at 0 points along the pan direction, horizontal
    p0 = scan_points(np.array([2.0]), 0.0, 0.01, t)[0]
    assert p0 - t[:3, 3] == pytest.approx(2.0 * np.array([math.cos(0.7), math.sin(0.7), 0.0]))


# ---------------------------------------------------------------------------------------------
# VoxelMap


def independent_voxels(p: np.ndarray, s: float) -> np.ndarray:
    return np.unique(np.floor(p / s).astype(np.int64), axis=0)


def test_voxel_count_equals_unique_floor_count():
    rng = np.random.default_rng(7)
    s = 0.02
    p = np.concatenate([
        rng.uniform(-2.5, 3.5, (60_000, 3)),
        rng.integers(-100, 100, (2_000, 3)) * s,  # exactly on voxel and chunk boundaries
        rng.normal(0.0, 0.003, (3_000, 3)),  # dense around the origin, both signs
    ])
    vm = VoxelMap(voxel_size=s)
    for part in np.array_split(p, 17):
        vm.insert(part)
    ref = independent_voxels(p, s)
    assert len(vm) == len(ref)
    assert np.array_equal(np.unique(vm.indices(), axis=0), ref)
    assert vm.points().shape == (len(ref), 3) and vm.points().dtype == np.float32
    lo, hi = vm.bounds()
    assert lo == pytest.approx(ref.min(axis=0) * s) and hi == pytest.approx((ref.max(axis=0) + 1) * s)


def test_voxel_count_against_open3d_grid():
    # open3d's voxel_down_sample anchors its grid at min_bound - s/2: shift the points so that
    # anchor lands on a multiple of s and the two grids coincide; then the counts agree.
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(3)
    s = 0.05
    p = rng.uniform(0.0, 2.0, (20_000, 3))
    p[0] = (0.0, 0.0, 0.0)  # min bound exactly 0: grid anchor -s/2
    p += s / 2
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    n_o3d = len(pc.voxel_down_sample(s).points)
    vm = VoxelMap(voxel_size=s)
    vm.insert(p)
    assert abs(len(vm) - n_o3d) <= 0.001 * n_o3d  # only boundary rounding may differ
    assert len(vm) == len(independent_voxels(p, s))


def test_dirty_chunks_are_exactly_the_touched_ones():
    vm = VoxelMap(voxel_size=0.1, chunk_size=1.0)
    p = np.array([[0.05, 0.05, 0.05], [0.95, 0.5, 0.5], [1.05, 0.0, 0.0], [-0.05, 2.5, 0.3], [3.3, -1.2, -0.7]])
    expected = {(0, 0, 0), (1, 0, 0), (-1, 2, 0), (3, -2, -1)}
    assert {tuple(int(v) for v in c) for c in np.floor(p / 1.0)} == expected  # hand check
    assert vm.insert(p) == expected
    assert vm.take_dirty() == expected
    assert vm.take_dirty() == set()
    assert vm.insert(np.array([[0.55, 0.55, 0.55], [1.01, 0.02, 0.03]])) == {(0, 0, 0)}  # 2nd is old
    assert vm.take_dirty() == {(0, 0, 0)}
    assert vm.chunk_points((1, 0, 0)) == pytest.approx(np.array([[1.05, 0.05, 0.05]]))
    assert vm.chunk_points((9, 9, 9)).shape == (0, 3)


def test_reinserting_the_same_points_changes_nothing():
    rng = np.random.default_rng(1)
    p = rng.uniform(-1, 1, (5_000, 3))
    vm = VoxelMap()
    first = vm.insert(p)
    n, pts = len(vm), vm.points().copy()
    vm.take_dirty()
    assert vm.insert(p) == set()
    assert vm.insert(p[::-1]) == set()
    assert vm.take_dirty() == set()
    assert len(vm) == n and np.array_equal(vm.points(), pts)
    counts = np.concatenate([vm.chunk_counts(k) for k in sorted(first)])
    assert counts.sum() == 3 * len(p)  # hits are counted, they are just not a change


def test_values_keep_the_max_and_mark_chunks_when_they_rise():
    vm = VoxelMap(voxel_size=0.1)
    a = np.array([[0.05, 0.05, 0.05], [0.06, 0.04, 0.01], [2.5, 0.5, 0.5]])
    assert vm.insert(a[:1]) == {(0, 0, 0)}
    assert vm.chunk_values((0, 0, 0)) is None
    assert vm.insert(a[:2], np.array([3.0, 5.0])) == {(0, 0, 0)}  # same voxel: value 5
    assert vm.chunk_values((0, 0, 0)) == pytest.approx([5.0])
    assert vm.insert(a[:1], np.array([4.0])) == set()  # lower: no change
    assert vm.insert(a[2:], np.array([np.nan])) == {(2, 0, 0)}
    assert np.isnan(vm.chunk_values((2, 0, 0))).all()
    assert vm.insert(a, np.array([1.0, 6.0, 2.0])) == {(0, 0, 0), (2, 0, 0)}
    assert vm.chunk_values((0, 0, 0)) == pytest.approx([6.0])
    assert vm.chunk_values((2, 0, 0)) == pytest.approx([2.0])
    with pytest.raises(ValueError):
        vm.insert(a, np.array([1.0]))


def cube_points(chunk: tuple[int, int, int], n_side: int, s: float, chunk_size: float) -> np.ndarray:
    """n_side^3 distinct voxel centres inside one chunk."""
    g = (np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * s
    return g + np.asarray(chunk) * chunk_size


def test_eviction_drops_the_least_recently_updated_chunk():
    s, cs = 0.1, 1.0
    vm = VoxelMap(voxel_size=s, chunk_size=cs, max_voxels=200)
    a, b, c = (0, 0, 0), (1, 0, 0), (0, 1, 0)
    vm.insert(cube_points(a, 4, s, cs))  # 64
    vm.insert(cube_points(b, 4, s, cs))  # 64
    vm.insert(cube_points(a, 2, s, cs))  # touches a again (no change): b is now the oldest
    vm.take_dirty()
    changed = vm.insert(cube_points(c, 5, s, cs))  # 125: 253 > 200
    assert len(vm) <= 200
    assert b in changed and c in changed and a not in changed
    assert vm.chunk_points(b).shape == (0, 3) and b not in vm and a in vm
    assert vm.evicted_voxels == 64 and len(vm) == 64 + 125
    assert vm.take_dirty() == {b, c}
    # one insert bigger than the whole budget still leaves at most max_voxels
    vm.insert(np.random.default_rng(0).uniform(0, 5, (5_000, 3)))
    assert 0 < len(vm) <= 200


def test_memory_estimate_tracks_the_voxels():
    vm = VoxelMap()
    assert vm.memory_bytes() == 0 and vm.bounds() is None and len(vm) == 0
    vm.insert(np.random.default_rng(2).uniform(0, 2, (100_000, 3)))
    per_voxel = vm.memory_bytes() / len(vm)
    assert 8 <= per_voxel <= 12  # int32 key + uint32 count, plus a little per chunk


def test_non_finite_points_are_dropped_and_chunk_size_is_whole_voxels():
    vm = VoxelMap(voxel_size=0.03, chunk_size=1.0)
    assert vm.chunk_size == pytest.approx(33 * 0.03)
    vm.insert(np.array([[np.nan, 0, 0], [np.inf, 1, 1], [0.1, 0.1, 0.1]]), np.array([1.0, 2.0, 3.0]))
    assert len(vm) == 1 and vm.rejected_points == 2
    assert vm.chunk_values((0, 0, 0)) == pytest.approx([3.0])


@settings(max_examples=60, deadline=None)
@given(
    pts=hnp.arrays(np.float64, st.tuples(st.integers(1, 300), st.just(3)),
                   elements=st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)),
    s=st.sampled_from([0.01, 0.02, 0.05, 0.1, 0.3]),
    chunk=st.sampled_from([0.5, 1.0, 2.0]),
)
def test_every_inserted_point_lies_in_an_occupied_voxel(pts, s, chunk):
    vm = VoxelMap(voxel_size=s, chunk_size=max(chunk, s))
    vm.insert(pts)
    assert vm.contains(pts).all()
    occupied = {tuple(v) for v in vm.indices().tolist()}
    assert len(occupied) == len(vm) == len(independent_voxels(pts, s))
    centres = {}
    for k in vm.chunk_keys():
        for idx, c in zip(vm.chunk_indices(k).tolist(), vm.chunk_points(k)):
            centres[tuple(idx)] = c
    for p in pts:
        v = tuple(int(x) for x in np.floor(p / s))
        assert v in occupied
        # the voxel's cube holds the point (to rounding), its centre is within s/2 per axis
        assert np.all(np.asarray(v) * s <= p + 1e-9) and np.all(p < (np.asarray(v) + 1) * s + 1e-9)
        assert np.all(np.abs(centres[v] - p) <= s / 2 + 1e-5 * max(1.0, float(np.abs(p).max())))


def synthetic_sweep_scan(i: int, rng: np.random.Generator, beams: int) -> np.ndarray:
    """A vertical 270 deg fan from the middle of a 6 x 5 x 2.5 m room, the pan turning."""
    a = np.linspace(-0.75 * math.pi, 0.75 * math.pi, beams)
    pan = 0.004 * i
    d = np.column_stack((np.cos(a) * math.cos(pan), np.cos(a) * math.sin(pan), np.sin(a)))
    o = np.array([0.0, 0.0, 0.4])
    half = np.array([3.0, 2.5, 0.0])
    with np.errstate(divide="ignore"):
        tx = np.where(d[:, 0] != 0, half[0] / np.abs(d[:, 0]), np.inf)
        ty = np.where(d[:, 1] != 0, half[1] / np.abs(d[:, 1]), np.inf)
        tz = np.where(d[:, 2] > 0, (2.5 - o[2]) / d[:, 2], np.where(d[:, 2] < 0, o[2] / -d[:, 2], np.inf))
    r = np.minimum(np.minimum(tx, ty), tz) + rng.normal(0, 0.03, beams)
    return o + d * r[:, None]


def test_scan_insert_is_fast(desc):
    beams = desc.sensors.lidar_top.beams
    rng = np.random.default_rng(0)
    vm = VoxelMap()
    scans = [synthetic_sweep_scan(i, rng, beams) for i in range(400)]
    for p in scans[:200]:
        vm.insert(p)
    times = []
    for p in scans[200:]:
        t0 = time.perf_counter()
        vm.insert(p)
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 5e-3, f"median insert {np.median(times) * 1e3:.2f} ms"
    assert len(vm) == len(independent_voxels(np.concatenate(scans), vm.voxel_size))


# ---------------------------------------------------------------------------------------------
# colours


def test_height_colours_endpoints_are_the_lut_ends():
    c = height_colours(np.array([0.0, 2.0, -5.0, 9.0, np.nan]), 0.0, 2.0)
    assert c.dtype == np.uint8 and c.shape == (5, 3)
    first, last = colour.VIRIDIS_STOPS[0], colour.VIRIDIS_STOPS[-1]
    assert [tuple(r) for r in c] == [first, last, first, last, first]
    assert tuple(height_colours(np.array([1.0]), 1.0, 1.0)[0]) == first  # degenerate range


def test_luts_match_matplotlib():
    mpl = pytest.importorskip("matplotlib")
    t = np.linspace(0, 1, colour.LUT_SIZE)
    for lut, name in ((colour.HEIGHT_LUT, "viridis"), (colour.GAMMA_LUT, "inferno")):
        ref = np.rint(mpl.colormaps[name](t)[:, :3] * 255)
        assert np.abs(lut.astype(int) - ref).max() <= 5, name


def test_log_colours_are_monotone_and_floor_non_positive():
    v = np.geomspace(0.5, 2e4, 400)
    pos = colour.log_position(v, 1.0, 1e4)
    assert np.all(np.diff(pos) >= 0) and pos[0] == 0.0 and pos[-1] == 1.0
    c = log_colours(v, 1.0, 1e4).astype(float)
    lum = c @ np.array([0.2126, 0.7152, 0.0722])  # inferno brightens monotonically
    assert np.all(np.diff(lum) >= -1.0)
    low = tuple(colour.INFERNO_STOPS[0])
    assert [tuple(r) for r in log_colours(np.array([0.0, -3.0, np.nan, 1.0]), 1.0, 1e4)] == [low] * 4
    assert tuple(log_colours(np.array([1e4]), 1.0, 1e4)[0]) == tuple(colour.INFERNO_STOPS[-1])
    assert colour.log_position(np.array([100.0]), 1.0, 1e4)[0] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        log_colours(v, 0.0, 10.0)


def test_gamma_colour_scale_stops():
    stops = gamma_colour_scale(2.0, 5e3)
    values = [s.value for s in stops]
    assert values == [2.0, 10.0, 100.0, 1000.0, 5e3]
    for s in stops:
        assert s.rgb == tuple(int(x) for x in log_colours(np.array([s.value]), 2.0, 5e3)[0])
        assert s.hex.startswith("#") and len(s.hex) == 7
    assert stops[0].rgb == tuple(colour.INFERNO_STOPS[0]) and stops[-1].rgb == tuple(colour.INFERNO_STOPS[-1])
    assert [s.label for s in gamma_colour_scale()] == ["1", "10", "100", "1e3", "1e4"]


def test_scan_message_is_placed_at_its_stamp(desc):
    from groundstation.mapping.scans import scan_message_points
    from robot_agent.wire import messages as m

    pb = PoseBuffer(desc)
    for i in range(3):
        pb.add_odom(1.0 + 0.02 * i, 0.1 * i, 0.0, 0.0)
        pb.add_joints(1.0 + 0.02 * i, {"leg_2": 0.0, "arm_lift": 0.0, "pan": 0.0, "tilt": 0.0})
    spec = desc.sensors.lidar_front
    ranges = np.array([1.0, np.inf, 0.01, 2.0])
    msg = m.decode(m.encode(m.laser_scan(1.03, "lidar_front", -0.1, 0.1, ranges, spec.range_m.lo, spec.range_m.hi)),
                   "sensor_msgs/msg/LaserScan")
    p = scan_message_points(msg, pb)
    t = frames.base_in_odom(desc, 0.15, 0.0, 0.0) @ frames.front_lidar_in_base(desc, 0.0)
    # beam 0 (-0.1 rad, 1 m) and beam 3 (+0.2 rad, 2 m); inf and the too-near 0.01 m are not points
    local = np.array([[math.cos(-0.1), math.sin(-0.1), 0.0, 1.0], [2 * math.cos(0.2), 2 * math.sin(0.2), 0.0, 1.0]])
    assert p == pytest.approx((local @ t.T)[:, :3], abs=1e-6)  # ranges are float32 on the wire
    msg_late = m.decode(m.encode(m.laser_scan(9.0, "lidar_front", -0.1, 0.1, ranges, 0.02, 5.6)),
                        "sensor_msgs/msg/LaserScan")
    assert scan_message_points(msg_late, pb) is None


def test_mission_map_places_a_scan_once_its_pose_is_known(desc):
    """A scan newer than the last pose waits: offline until the pose comes (or the end of the file),
    live for POSE_WAIT_S after it arrived; then it is placed at its stamp."""
    from groundstation.mapping.mission_map import POSE_WAIT_S, MissionMap, PendingScan

    joints = {"leg_2": 0.0, "arm_lift": 0.0, "pan": 0.0, "tilt": 0.0}
    mm = MissionMap(desc)
    ranges = np.full(8, 1.5, dtype=np.float32)
    for stamp in (1.0, 2.0):
        mm.add_scan(PendingScan("scan_front", stamp, ranges, -0.2, 0.05, 0.05, 5.0, arrived=10.0))
    for i in range(3):
        mm.add_odom(0.9 + 0.05 * i, 0.1 * i, 0.0, 0.0)
        mm.add_joints(0.9 + 0.05 * i, joints)
    assert mm.insert_ready_scans() == 1  # the scan at 1.0 s; the one at 2.0 s waits for its pose
    assert mm.stats.scans_placed == 1 and mm.stats.queue_len == 1
    assert mm.live_scan("scan_front").stamp == 1.0 and len(mm.live_scan("scan_front").points) == 8
    assert mm.take_dirty() == mm.all_chunks() != set()
    assert mm.insert_ready_scans(now=10.0 + POSE_WAIT_S / 2) == 0  # live, still waiting
    assert mm.insert_ready_scans(now=10.0 + POSE_WAIT_S) == 1  # waited long enough: no pose that far on
    assert mm.stats.scans_unplaced == 1 and mm.stats.queue_len == 0 and not mm.take_dirty()
