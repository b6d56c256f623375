"""Localization from the robot's own sensors (robot_agent.localization, robot_agent.agent.pose):
scan matching against the default world's walls, the filter against its closed forms, and the
agent's estimate against the simulator's truth with slipping wheels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.localization import KeyframeMap, Match, PoseFilter, ScanMatcher, scan_points_2d, se2
from robot_agent.localization.pose_filter import FilterConfig
from robot_agent.model import frames
from robot_agent.sim.body import SlipModel
from robot_agent.sim.lidar import LidarModel
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world import load_world
from robot_agent.wire import messages as m
from robot_agent.wire.status import StatusReport

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def world(desc):
    return load_world(None, desc)


def front_scan_in_base(desc, world, pose, seed=0) -> np.ndarray:
    lidar = LidarModel(desc.sensors.lidar_front, Raycaster(world), np.random.default_rng(seed))
    mount = frames.front_lidar_in_base(desc, 0.0)
    ranges = lidar.scan(frames.base_in_odom(desc, *pose) @ mount)
    pts = scan_points_2d(ranges, lidar.angle_min, lidar.angle_increment, lidar.range_min, lidar.range_max)
    return pts @ mount[:2, :2].T + mount[:2, 3]


def test_se2_compose_inverse_between():
    a, b = np.array([1.0, 2.0, 0.5]), np.array([-0.3, 0.4, -1.2])
    np.testing.assert_allclose(se2.to_matrix(se2.compose(a, b)), se2.to_matrix(a) @ se2.to_matrix(b), atol=1e-12)
    np.testing.assert_allclose(se2.compose(a, se2.inverse(a)), 0.0, atol=1e-12)
    np.testing.assert_allclose(se2.compose(a, se2.between(a, b)), b, atol=1e-12)
    np.testing.assert_allclose(se2.from_matrix(se2.to_matrix(b)), b, atol=1e-12)


def test_a_scan_matches_the_map_of_another_from_a_wrong_guess(desc, world):
    start = np.array([1.5, 0.0, 0.2])  # inside the cell
    kmap = KeyframeMap()
    kmap.add(front_scan_in_base(desc, world, start) @ se2.rotation(start[2]).T + start[:2])
    for seed, truth in enumerate(([1.7, 0.1, 0.25], [2.0, -0.3, 0.6], [1.3, 0.2, 0.0]), start=1):
        truth = np.array(truth)
        match = ScanMatcher().match(front_scan_in_base(desc, world, truth, seed), truth + [0.08, -0.06, 0.04], kmap)
        assert match.ok and match.fitness > 0.75, match.reason
        assert np.hypot(*(match.pose - truth)[:2]) < 0.01 and abs(match.pose[2] - truth[2]) < math.radians(0.5)
        assert match.rmse_m < 3 * desc.sensors.lidar_front.noise_m


def test_a_corridor_pins_the_pose_across_it_not_along_it():
    # Two walls 0.3 m apart along x: a slide along x changes no residual.
    x = np.arange(-2.0, 2.0, 0.01)
    walls = np.vstack([np.column_stack([x, np.full_like(x, 0.15)]), np.column_stack([x, np.full_like(x, -0.15)])])
    kmap = KeyframeMap()
    kmap.add(walls)
    scan = walls[np.abs(walls[:, 0]) < 1.0] + [0.0, 0.0]
    match = ScanMatcher().match(scan, np.array([0.0, 0.01, 0.0]), kmap)
    assert match.ok
    std = np.sqrt(np.diag(match.covariance))
    assert std[1] < 0.005 and std[2] < math.radians(0.5)  # across and in heading: known
    assert std[0] > 100 * std[1]  # along: not


def test_the_filter_grows_with_odometry_and_fuses_as_its_closed_forms(desc):
    cfg = FilterConfig(map_floor_m=0.0, map_floor_rad=0.0)
    f = PoseFilter(np.zeros(3), np.zeros(3), cfg)
    f.predict(np.array([2.0, 0.0, 0.0]))  # 2 m straight ahead
    sd = cfg.slip_per_m * 2.0
    np.testing.assert_allclose(np.diag(f.P), [sd**2, sd**2, (cfg.yaw_per_m * 2.0) ** 2], rtol=1e-12)
    np.testing.assert_allclose(f.x, [2.0, 0.0, 0.0])
    # a match as certain as the prediction lands halfway (K = 1/2), and halves the covariance
    z = np.array([2.04, -0.02, 0.01])
    P = f.P.copy()
    assert f.update(Match(z, 1.0, 0.01, P.copy(), 500, True))
    np.testing.assert_allclose(f.x, [2.02, -0.01, 0.005], atol=1e-12)
    np.testing.assert_allclose(f.P, P / 2, atol=1e-15)
    # the correction makes map -> odom -> base the estimate
    np.testing.assert_allclose(se2.compose(f.correction(), f.odom), f.x, atol=1e-12)
    # a match 10 sigma off is not believed, and leaves the estimate where it was
    x_before = f.x.copy()
    assert not f.update(Match(f.x + [0.5, 0.0, 0.0], 1.0, 0.01, P / 100, 500, True))
    np.testing.assert_allclose(f.x, x_before)
    assert f.health().rejected == 1


def run_transit_with_slip(desc, world, slip: SlipModel, seed: int):
    """The port transit and a sideways drive inside the cell, with slipping wheels: (truth, estimate,
    odometry) poses every 0.1 s, and the agent."""
    clock = SimClock()
    sim = SimulatedMirrax(desc, world, clock.now, slip=slip, seed=seed)
    agent = Agent(desc, sim.robot, clock)  # the default pose source: scan matching
    assert agent.pose_source == "scan_matching"
    rows = []

    def run(seconds: float) -> None:
        for _ in range(round(seconds / 0.1)):
            agent.run_for(0.1)
            rows.append((sim.robot.ground_truth.pose()[:3], agent.x[:3].copy(), agent.odometry.x[:3].copy()))

    run(0.5)
    agent.submit("cmd_mode", m.mode_command(assist=m.TRANSIT_PORT))
    run(0.1)
    while agent.assist.active and agent.clock.now() < 150.0:
        run(1.0)
    for twist in ((0.0, 0.15, 0.0), (0.2, 0.0, 0.0), (0.0, -0.15, 0.0), (0.0, 0.0, 0.3)):
        for _ in range(30):  # 3 s each, the pilot's way: a command every 0.1 s
            agent.submit("cmd_vel", m.twist(*twist))
            run(0.1)
    run(1.0)
    truth, est, odo = (np.array(a) for a in zip(*rows, strict=True))
    return truth, est, odo, agent


def ate(poses: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((poses[:, :2] - truth[:, :2]) ** 2, axis=1))))


def test_through_the_port_with_slipping_wheels_the_estimate_stays_true(desc, world):
    truth, est, odo, agent = run_transit_with_slip(desc, world, SlipModel(0.05, 0.02), seed=3)
    status = StatusReport.from_msg(agent.status_message(agent.clock.now(), agent.supervisor.mode))
    assert status.assist_step.startswith("done"), status.assist_step  # odometry's frame steers the pass
    assert truth[-1][0] > 1.0  # in the cell
    ate_est, ate_odo = ate(est, truth), ate(odo, truth)
    assert ate_est < 0.03 and ate_est < ate_odo / 2, (ate_est, ate_odo)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    assert err.max() < 0.06, err.max()
    assert status.localization in ("tracking", "odometry") and status.pose_std_m < 0.05


def test_odometry_takes_the_legs_motion_from_their_angles_and_the_first_reading_as_where_they_are(desc):
    """The legs turn the wheels about their joints over a step by how far they moved, which the
    encoders give exactly; the first reading only says where they are (the start's legs are a
    guess on hardware), so a robot switched on with its legs folded does not jump."""
    from robot_agent.agent.odometry import WheelOdometry
    from robot_agent.model.kinematics import KinematicParams, actuation_matrix

    kp = KinematicParams.from_description(desc)
    odo = WheelOdometry(kp, np.zeros(5))
    folded = np.array([1.2, -0.7])
    odo.update(0.01, np.zeros(4), folded, np.zeros(2))
    assert np.array_equal(odo.x, [0.0, 0.0, 0.0, *folded])  # no jump from the guess
    # the legs move 0.01 rad in a step while the rate read at its end says 2 rad/s: the wheels that
    # compensated exactly for the 0.01 rad leave the base where it was
    step = np.array([0.01, -0.01])
    mid = np.concatenate([np.zeros(3), folded + step / 2])
    wheels = actuation_matrix(kp, mid)[:4] @ np.concatenate([np.zeros(3), step / 0.01])
    odo.update(0.01, wheels, folded + step, np.array([2.0, -2.0]))
    assert np.abs(odo.x[:3]).max() < 1e-12
    assert np.allclose(odo.x[3:], folded + step)
