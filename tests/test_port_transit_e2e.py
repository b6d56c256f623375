""""Transit port" end to end in simulated time: the agent's loop with the assistant against the
simulated MIRRAX in the default world (3D clearance on), no Zenoh. From the demo's start pose it
ends inside the cell with the legs at U, never touching a solid; cancel, the e-stop and the pilot's
own commands end it at once."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from port_scenes import wholly_in_the_cell

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import WHEELS, Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.sim.world import StartPose, load_world
from robot_agent.wire import messages as m
from robot_agent.wire.status import StatusReport

DEG = math.pi / 180
STEPS = ["find", "align", "fold", "approach", "straighten", "pass", "open", "done"]
TRANSIT_LIMIT_S = 120.0


def make_agent(desc, world):
    clock = SimClock()
    sim = SimulatedMirrax(desc, world, clock.now)
    agent = Agent(desc, sim.robot, clock)
    agent.run_for(0.5)
    return agent, sim


def status(agent: Agent) -> StatusReport:
    return StatusReport.from_msg(agent.status_message(agent.clock.now(), agent.supervisor.mode))


def start(agent: Agent) -> None:
    agent.submit("cmd_mode", m.mode_command(assist=m.TRANSIT_PORT))
    agent.run_for(0.02)
    assert (agent.outcome.command, agent.outcome.text) == ("cmd_mode", "accepted")
    assert status(agent).assist_active


def fly(agent: Agent, sim: SimulatedMirrax, limit: float = TRANSIT_LIMIT_S) -> tuple[list[str], bool]:
    """Run until the assist ends: the steps it went through, and whether the robot ever touched a solid."""
    steps, touched = [], False
    end = agent.clock.now() + limit
    while agent.clock.now() < end:
        agent.run_for(0.05)
        touched |= bool(agent._collision or sim.body.last_collision)
        step = status(agent).assist_step.split(":")[0]
        if not steps or steps[-1] != step:
            steps.append(step)
        if not agent.assist.active:
            break
    return steps, touched


def test_transit_port_from_the_demos_start_ends_in_the_cell_at_u(desc, capsys):
    world = load_world(None, desc)
    agent, sim = make_agent(desc, world)
    assert sim.body.pose()[:3] == pytest.approx([world.start.x, world.start.y, world.start.theta])
    start(agent)
    t0 = agent.clock.now()
    steps, touched = fly(agent, sim)
    st = status(agent)
    assert st.assist == "transit_port" and not st.assist_active
    assert st.assist_step.startswith("done: in "), st.assist_step
    transit_s = agent.clock.now() - t0
    assert steps == STEPS
    assert not touched  # never in contact with a solid, wheels, tubes and head checked in 3D
    agent.run_for(1.0)
    x = sim.body.pose()
    np.testing.assert_allclose(x[3:], [0.0, 0.0], atol=1.0 * DEG)  # at U
    assert wholly_in_the_cell(desc, x), x
    assert sim.arm_lift.position == pytest.approx(math.radians(desc.limits.arm_lift_deg.lo))
    assert not st.port_transit  # off again once open
    assert transit_s < TRANSIT_LIMIT_S
    with capsys.disabled():
        print(f"\ntransit port: {transit_s:.1f} s simulated from the demo's start ({st.assist_step})")


def test_transit_port_lowers_a_raised_arm_and_passes_from_another_pose(desc, world):
    w = copy.copy(world)
    w.start = StartPose(-2.0, -0.25, -8 * DEG, (0.0, 0.0))
    agent, sim = make_agent(desc, w)
    agent.submit("cmd_arm", m.joint_state(["arm_lift"], [40 * DEG]))
    agent.run_for(4.0)
    assert sim.arm_lift.position == pytest.approx(40 * DEG, abs=1 * DEG)
    start(agent)
    steps, touched = fly(agent, sim)
    assert status(agent).assist_step.startswith("done"), status(agent).assist_step
    assert steps == STEPS and not touched
    assert sim.arm_lift.position < 1 * DEG
    assert wholly_in_the_cell(desc, sim.body.pose())


def run_until(agent: Agent, step: str, limit: float = 30.0) -> None:
    end = agent.clock.now() + limit
    while status(agent).assist_step.split(":")[0] != step:
        agent.run_for(0.05)
        assert agent.clock.now() < end, status(agent).assist_step


def wheel_goals(agent: Agent) -> np.ndarray:
    return np.array([agent.servos.servos[w].goal for w in WHEELS])


@pytest.mark.parametrize(
    ("stop", "how", "why"),
    [
        (lambda a: a.submit("cmd_mode", m.mode_command(cancel=True)), "cancelled", "cmd_mode cancel"),
        (lambda a: a.submit("estop", m.bool_msg(True)), "stopped", "e-stop"),
    ],
    ids=["cancel", "estop"],
)
def test_cancel_and_the_estop_end_it_at_once(desc, world, stop, how, why):
    agent, sim = make_agent(desc, world)
    start(agent)
    run_until(agent, "align")
    agent.run_for(2.0)
    assert agent.odometry.body_twist()[0] > 0.1 and np.all(np.abs(wheel_goals(agent)) > 1.0)
    stop(agent)
    agent.run_for(1.0 / agent.rate_hz)  # one tick
    st = status(agent)
    assert not st.assist_active and st.assist_step == f"{how}: align: {why}"
    np.testing.assert_array_equal(wheel_goals(agent), 0.0)  # the wheels are told to stop at once
    agent.run_for(0.5)
    assert abs(agent.odometry.body_twist()[0]) < 1e-3
    agent.run_for(2.0)  # and nothing starts them again
    assert abs(agent.odometry.body_twist()[0]) < 1e-3 and not agent.assist.active


def test_the_pilot_takes_over(desc, world):
    agent, sim = make_agent(desc, world)
    start(agent)
    run_until(agent, "align")
    agent.submit("cmd_vel", m.twist(0.0, 0.0, 0.0))  # a stick at rest asks for nothing: the assist goes on
    agent.run_for(0.5)
    assert status(agent).assist_active and agent.odometry.body_twist()[0] > 0.05
    agent.submit("cmd_vel", m.twist(0.0, 0.1, 0.0))
    agent.run_for(0.02)
    assert (agent.outcome.command, agent.outcome.text) == ("cmd_vel", "accepted")
    st = status(agent)
    assert not st.assist_active and st.assist_step == "cancelled: align: cmd_vel from the pilot: the pilot takes over"
    for _ in range(20):
        agent.submit("cmd_vel", m.twist(0.0, 0.1, 0.0))
        agent.run_for(0.05)
    vx, vy, _ = agent.odometry.body_twist()
    assert vy == pytest.approx(0.1, rel=0.05) and abs(vx) < 0.01  # the pilot's twist, not the assistant's


def test_a_refused_pilot_command_still_ends_it_and_says_so(desc, world):
    agent, _ = make_agent(desc, world)
    start(agent)
    run_until(agent, "align")
    agent.run_for(1.0)
    agent.submit("cmd_legs", m.joint_state(["leg_1", "leg_2"], [70 * DEG, -70 * DEG]))  # while driving
    agent.run_for(0.02)
    assert agent.outcome.command == "cmd_legs"
    assert agent.outcome.text.startswith("refused: base is")
    assert agent.outcome.text.endswith("(transit_port cancelled: the pilot takes over)")
    assert status(agent).assist_step == "cancelled: align: cmd_legs from the pilot: the pilot takes over"


def test_start_is_refused_with_a_reason(desc, world):
    agent, _ = make_agent(desc, world)
    agent.submit("estop", m.bool_msg(True))
    agent.submit("cmd_mode", m.mode_command(assist=m.TRANSIT_PORT))
    agent.run_for(0.02)
    assert agent.outcome.text == "refused: cannot start transit_port while the e-stop is latched"
    assert not status(agent).assist_active and status(agent).assist == ""
    agent.submit("estop", m.bool_msg(False))
    bad = m.mode_command()
    bad.assist = "dance"  # not one the builder would make
    agent.submit("cmd_mode", bad)
    agent.run_for(0.02)
    assert agent.outcome.text == "refused: unknown assist 'dance'"
    start(agent)
    agent.submit("cmd_mode", m.mode_command(assist=m.TRANSIT_PORT))
    agent.run_for(0.02)
    assert agent.outcome.text.startswith("refused: transit_port is already running")


def test_a_fold_that_turns_the_base_faces_the_port_again_and_passes(desc, world):
    """Measured on a starved demo (its loop at 20 Hz): the fold turned the base 15 deg and slid it
    44 mm, and close to the wall the channel then shows no gap. The assistant turns back onto the
    axis it had before the fold, then refines it head-on and goes on."""
    agent, sim = make_agent(desc, world)
    start(agent)
    run_until(agent, "approach")
    # What the starved fold did to the base: the wheels turned it, so odometry saw it as well (an
    # unseen jump this size is a lost robot, which the localization tests cover).
    moved = np.array([0.019, -0.044, -0.265])
    sim.body.x[:3] += moved
    agent.odometry.x[:3] += moved
    agent.run_for(0.2)
    assert "facing the port again" in status(agent).assist_step, status(agent).assist_step
    steps, touched = fly(agent, sim)
    assert status(agent).assist_step.startswith("done"), status(agent).assist_step
    assert steps[:1] == ["approach"] and steps[-4:] == ["straighten", "pass", "open", "done"], steps
    assert not touched
    assert wholly_in_the_cell(desc, sim.body.pose())
