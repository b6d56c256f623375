"""The agent's loop against the simulated MIRRAX, stepped in simulated time (faster than real time).

Commands go in through the same queue the Zenoh subscribers feed; tests/test_agent_zenoh.py
drives the same agent over real Zenoh sessions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.wire import messages as m

DEG = math.pi / 180


@pytest.fixture
def agent(desc, world):
    clock = SimClock()
    sim = SimulatedMirrax(desc, world, clock.now)
    return Agent(desc, sim.robot, clock)


def truth(agent: Agent) -> np.ndarray:
    """Where the simulated robot truly is (its ground truth, as the agent reads it)."""
    return agent.robot.ground_truth.pose()


def drive(agent: Agent, twist: tuple[float, float, float], seconds: float, rate_hz: float = 20.0) -> None:
    """Send cmd_vel at rate_hz for seconds, as a joystick held does."""
    for _ in range(round(seconds * rate_hz)):
        agent.submit("cmd_vel", m.twist(*twist))
        agent.run_for(1.0 / rate_hz)


def settle(agent: Agent, seconds: float = 1.0) -> None:
    agent.run_for(seconds)


def test_twist_moves_odom_the_right_way_at_the_right_speed(agent, desc):
    settle(agent, 0.2)
    x0 = agent.odometry.x.copy()
    drive(agent, (0.2, 0.0, 0.0), 2.0)
    vx, vy, wz = agent.odometry.body_twist()
    assert vx == pytest.approx(0.2, rel=0.02) and abs(vy) < 1e-3 and abs(wz) < 1e-3
    # sideways: Mecanum wheels move the U straight to its left
    drive(agent, (0.0, 0.15, 0.0), 2.0)
    vx, vy, _ = agent.odometry.body_twist()
    assert vy == pytest.approx(0.15, rel=0.02) and abs(vx) < 1e-3
    settle(agent)
    moved = agent.odometry.x - x0
    # 2 s at 0.2 m/s forward, then 2 s at 0.15 m/s left which runs on until the watchdog stops
    # it; the servos' lag at the start and at the stop cancel
    assert moved[0] == pytest.approx(0.2 * 2.0, abs=0.01)
    assert moved[1] == pytest.approx(0.15 * (2.0 + desc.control.watchdog_s), abs=0.01)
    # without slip the wheel odometry agrees with the ground truth
    np.testing.assert_allclose(agent.odometry.x, truth(agent), atol=1e-6)


def test_turning_in_place(agent):
    drive(agent, (0.0, 0.0, 0.5), 2.0)
    assert agent.odometry.body_twist()[2] == pytest.approx(0.5, rel=0.02)
    assert agent.x[2] > 0.8


def test_silence_stops_the_wheels(agent, desc):
    drive(agent, (0.3, 0.0, 0.0), 1.0)
    watchdog = desc.control.watchdog_s
    agent.run_for(watchdog - 0.1)  # still within the watchdog: goals still 0.3 m/s
    assert agent.odometry.body_twist()[0] == pytest.approx(0.3, rel=0.05)
    agent.run_for(0.4)  # watchdog fired; the first-order wheels have slowed
    assert abs(agent.odometry.body_twist()[0]) < 0.3 * 0.2
    agent.run_for(0.5)
    assert abs(agent.odometry.body_twist()[0]) < 1e-3
    assert agent.supervisor.watchdog_active


def test_legs_refused_while_driving_then_applied(agent):
    drive(agent, (0.2, 0.0, 0.0), 0.5)
    agent.submit("cmd_legs", m.joint_state(["leg_1", "leg_2"], [70 * DEG, -70 * DEG]))
    agent.run_for(0.02)
    assert agent.outcome.command == "cmd_legs"
    assert agent.outcome.text.startswith("refused:") and "move" in agent.outcome.text
    settle(agent, 1.5)  # stop, then the dwell time
    agent.submit("cmd_legs", m.joint_state(["leg_1", "leg_2"], [70 * DEG, -70 * DEG]))
    agent.run_for(0.02)
    assert agent.outcome.text == "accepted"
    before = truth(agent)[:3].copy()
    agent.run_for(3.0)
    legs = [agent.states["leg_1"].position, agent.states["leg_2"].position]
    np.testing.assert_allclose(legs, [70 * DEG, -70 * DEG], atol=0.6 * DEG)
    # the wheels turned with the legs so the base stayed where it was (no drag)
    assert np.linalg.norm(truth(agent)[:2] - before[:2]) < 0.015
    # and driving is refused while they move
    settle(agent, 1.0)
    agent.submit("cmd_legs", m.joint_state(["leg_1"], [30 * DEG]))
    agent.run_for(0.1)
    assert agent.outcome.text == "accepted" and agent.supervisor.mode.value == "reconfiguring"
    agent.submit("cmd_vel", m.twist(0.2, 0, 0))
    agent.run_for(0.02)
    assert agent.outcome.command == "cmd_vel" and "refused" in agent.outcome.text


def test_cannot_drive_through_a_wall(agent):
    drive(agent, (0.3, 0.0, 0.0), 8.0)  # 2.4 m towards a wall 1.75 m ahead
    x = truth(agent)
    # at the U the front wheels reach furthest forward: l1 + half a wheel's length
    reach = agent.desc.geometry.l1 + agent.desc.geometry.wheel_length / 2
    assert -reach - 0.01 < x[0] <= -reach  # stopped at the wall face (x = 0), not through it
    assert agent._collision == ["port_wall"]
    status = agent.status_message(agent.clock.now(), agent.supervisor.mode)
    assert any("port_wall" in f for f in status.faults)


def reconfigure(agent: Agent, legs_deg: tuple[float, float], port_transit: bool = False) -> str:
    settle(agent, 1.0)
    if port_transit:
        agent.submit("cmd_mode", m.mode_command(port_transit=1))
    agent.submit("cmd_legs", m.joint_state(["leg_1", "leg_2"], [legs_deg[0] * DEG, legs_deg[1] * DEG]))
    agent.run_for(0.02)
    outcome = agent.outcome.text
    agent.run_for(4.0)
    return outcome


def test_straight_line_needs_port_transit(agent):
    assert "straight-line" in reconfigure(agent, (90, -90))
    assert reconfigure(agent, (90, -90), port_transit=True) == "accepted"
    assert agent.x[3] == pytest.approx(90 * DEG, abs=DEG)


def test_driven_blind_even_the_straight_line_meets_the_port_rim(desc, world):
    """The port is checked in 3D: a wheel has about 2 mm to spare in the round port, so the straight
    line driven blind on the port's axis goes through, and 3 mm off it (what a slip or an unchecked
    reconfiguration leaves) it stops at the rim (the port-transit assistant lines the robot up:
    tests/test_port_transit_e2e.py). The trapezoid is stopped at the wall face."""
    def attempt(legs_deg, port_transit, off_axis_m=0.0):
        clock = SimClock()
        sim = SimulatedMirrax(desc, world, clock.now)
        agent = Agent(desc, sim.robot, clock)
        assert reconfigure(agent, legs_deg, port_transit) == "accepted"
        assert abs(sim.body.x[1] - world.start.y) < 0.002  # the reconfiguration kept the base still
        sim.body.x[1] = world.start.y + off_axis_m
        drive(agent, (0.3, 0.0, 0.0), 12.0)  # 3.6 m: from the outer area through the 0.5 m wall
        return agent

    front = desc.geometry.l1 + desc.geometry.l3 + desc.geometry.wheel_width / 2
    on_axis = attempt((90, -90), True)
    assert truth(on_axis)[0] > 0.5 + front  # through the 0.5 m wall, its rear wheel past it
    assert on_axis._collision == []
    line = attempt((90, -90), True, off_axis_m=0.003)
    assert -front - 0.01 < truth(line)[0] < 0.5 - front  # its front wheel at the port, not through it
    assert line._collision == ["port_wall"]
    trapezoid = attempt((70, -70), False)
    assert truth(trapezoid)[0] < 0.0
    assert trapezoid._collision == ["port_wall"]


def test_go_to_goal_tracks_a_trajectory(agent):
    settle(agent, 0.5)
    x0 = agent.x.copy()
    agent.submit("cmd_goal", m.pose_stamped(0.0, "odom", x0[0] + 0.5, x0[1] + 0.3, yaw=0.3))
    agent.run_for(0.02)
    assert agent.outcome.text == "accepted"
    agent.run_for(12.0)
    assert agent.tracker is None
    np.testing.assert_allclose(agent.x[:3], [x0[0] + 0.5, x0[1] + 0.3, 0.3], atol=0.012)
    np.testing.assert_allclose(agent.x[3:], x0[3:], atol=1e-3)  # legs fixed


def test_estop_latches_until_reset(agent):
    drive(agent, (0.3, 0.0, 0.0), 1.0)
    agent.submit("estop", m.bool_msg(True))
    agent.run_for(0.5)
    drive(agent, (0.3, 0.0, 0.0), 0.5)
    assert "e-stop" in agent.outcome.text and agent.outcome.refused
    assert abs(agent.odometry.body_twist()[0]) < 0.01
    agent.submit("estop", m.bool_msg(False))
    agent.run_for(0.02)
    assert agent.outcome.text == "accepted"
    drive(agent, (0.3, 0.0, 0.0), 1.0)
    assert agent.odometry.body_twist()[0] == pytest.approx(0.3, rel=0.05)


def test_stop_and_scan_sweeps_the_pan_and_returns(agent):
    settle(agent, 1.0)
    agent.submit("cmd_scan", m.scan_command(-1.0, 1.0, 0.5))
    agent.run_for(0.02)
    assert agent.outcome.text == "accepted"
    pans = []
    for _ in range(90):  # 2 s out to -1, 4 s sweep, 2 s back
        agent.run_for(0.1)
        pans.append(agent.states["pan"].position)
    assert min(pans) < -0.95 and max(pans) > 0.95
    assert abs(pans[-1]) < 0.02  # back where it started
    agent.submit("cmd_scan", m.scan_command(-9.0, 1.0, 0.5))
    agent.run_for(0.02)
    assert "pan_from" in agent.outcome.text and agent.outcome.refused
