"""The simulated robot's 3D clearance (robot_agent.sim.clearance) in the round 150 mm port: the
lowered sensor head passes and a raised one does not; the wheels' circles against the port's
circle; the head's height is Table I's; a lever raised in the port stalls against it."""

from __future__ import annotations

import copy
import math
import time

import numpy as np
import pytest

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.description import DEFAULT_DESCRIPTION, DescriptionError, parse_description
from robot_agent.sim.clearance import STEP_HEIGHT_M, RobotClearance, head_top_at, overall_height, slice_heights
from robot_agent.sim.world import StartPose
from robot_agent.sim.world_builder import LAYOUT
from robot_agent.wire import messages as m

DEG = math.pi / 180
STRAIGHT = (90 * DEG, -90 * DEG)
TABLE_I_HEIGHT_M = 0.13  # paper, Table I: overall height (the arm lowered)
MID_WALL = sum(LAYOUT.wall_x) / 2


@pytest.fixture(scope="module")
def clearance(desc, world):
    return RobotClearance(desc, world)


def straight(x: float, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return np.array([x, y, yaw, *STRAIGHT])


def parts(clearance: RobotClearance, x: np.ndarray, lift: float = 0.0) -> set[str]:
    return {c.part for c in clearance.contacts(x, lift)}


def test_the_lowered_robot_is_table_i_tall(desc):
    assert overall_height(desc, 0.0) == pytest.approx(TABLE_I_HEIGHT_M)
    assert head_top_at(desc, 0.0) == pytest.approx(TABLE_I_HEIGHT_M)
    # the top LiDAR inside the head, below its top
    assert desc.arm.pan_to_tilt + desc.arm.tilt_to_sensor <= desc.arm.head_height
    # raised, the head goes well above the 150 mm port
    assert head_top_at(desc, math.radians(desc.limits.arm_lift_deg.hi)) > 2 * LAYOUT.port_radius + 0.1
    heights = slice_heights(desc)
    assert heights[0] == STEP_HEIGHT_M and heights[-1] <= head_top_at(desc, math.pi / 2)


def test_a_head_too_short_for_its_lidar_is_refused():
    text = DEFAULT_DESCRIPTION.read_text()
    assert "head_height = 0.0485" in text
    with pytest.raises(DescriptionError, match="arm.*top LiDAR"):
        parse_description(text.replace("head_height = 0.0485", "head_height = 0.02"), "robot.toml")


def test_the_straight_robot_on_the_axis_passes_all_the_way_through(clearance):
    for x in np.arange(-1.0, 1.3, 0.05):  # from the outer area, through the wall, into the cell
        assert clearance.collides(straight(float(x)), 0.0) == [], x


def test_a_raised_head_hits_the_top_of_the_port(clearance, desc):
    x = straight(MID_WALL - desc.arm.lever_length)  # the head (at the lever's tip) in mid-wall
    assert clearance.collides(x, 0.0) == []
    assert clearance.collides(x, 1 * DEG) == []  # a degree of lift still fits under the top
    for lift_deg in (3, 10, 45, 90):
        assert clearance.collides(x, lift_deg * DEG) == ["port_wall"], lift_deg
        assert parts(clearance, x, lift_deg * DEG) == {"head"}
    # the same lift in the open hits nothing
    assert clearance.collides(np.array([-1.75, 0.0, 0.0, 0.0, 0.0]), 90 * DEG) == []


def test_the_wheels_circles_against_the_ports_circle(clearance, desc):
    """A wheel (radius r_w, resting on the floor) in the round port (radius R, its bottom at the
    floor) has, at height z, the port's half chord less its own to spare either side; the check's
    lowest slice (STEP_HEIGHT_M) is where that is least: about 2.5 mm."""
    g = desc.geometry
    r, big, z = g.wheel_radius, LAYOUT.port_radius, STEP_HEIGHT_M
    spare = math.sqrt(2 * big * z - z * z) - math.sqrt(2 * r * z - z * z)
    assert 0.002 < spare < 0.003
    x0 = -0.2  # wheels 3 and 4 in the wall, the rest outside
    assert clearance.collides(straight(x0, spare - 0.0005), 0.0) == []
    assert clearance.collides(straight(x0, -(spare - 0.0005)), 0.0) == []
    for y in (spare + 0.0005, -(spare + 0.0005)):
        hit = clearance.contacts(straight(x0, y), 0.0)
        assert hit and {c.part for c in hit} <= {"wheel_3", "wheel_4"}, y
        assert {c.height for c in hit} == {z}  # at the floor, where the circles meet
    # 10 mm off, the wheels meet the port higher up too, and the head its top
    hit = clearance.contacts(straight(x0, 0.01), 0.0)
    assert {"wheel_3", "wheel_4", "head"} <= {c.part for c in hit}
    assert max(c.height for c in hit if c.part.startswith("wheel")) > 0.01
    # turned by a quarter of a degree the front wheel is 2.7 mm across at 0.6 m: it touches
    assert clearance.collides(straight(x0, 0.0, 0.25 * DEG), 0.0) == ["port_wall"]


def test_the_u_and_the_l_do_not_fit(clearance):
    assert clearance.collides(np.array([MID_WALL, 0.0, 0.0, 0.0, 0.0]), 0.0) == ["port_wall"]
    # in L the front leg and the body go in; the rear leg at the U stops at the face
    assert clearance.collides(np.array([0.1, 0.0, 0.0, 0.0, -90 * DEG]), 0.0) == []
    assert parts(clearance, np.array([0.3, 0.0, 0.0, 0.0, -90 * DEG])) >= {"wheel_2", "leg_1"}


def test_the_check_is_fast_enough_for_100_hz(clearance):
    x = straight(0.1, 0.001)
    clearance.collides(x, 0.0)
    n = 200
    t0 = time.perf_counter()
    for _ in range(n):
        clearance.collides(x, 0.0)
    assert (time.perf_counter() - t0) / n < 2e-3


def test_an_arm_raised_in_the_port_stalls_against_it(desc, world):
    w = copy.copy(world)
    w.start = StartPose(MID_WALL - desc.arm.lever_length, LAYOUT.port_y, 0.0, STRAIGHT)
    clock = SimClock()
    sim = SimulatedMirrax(desc, w, clock.now)
    agent = Agent(desc, sim.robot, clock)
    agent.run_for(1.0)
    agent.submit("cmd_arm", m.joint_state(["arm_lift"], [30 * DEG]))
    agent.run_for(3.0)
    assert agent.outcome.text == "accepted" or agent.outcome.command != "cmd_arm"
    assert sim.arm_lift.position < 3 * DEG  # stopped by the top of the port
    assert agent._collision == ["port_wall"]
    status = agent.status_message(clock.now(), agent.supervisor.mode)
    assert any("port_wall" in f for f in status.faults)
