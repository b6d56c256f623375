"""The agent's safety layer in lockstep with the simulated robot: the latched software e-stop,
bounded command intake, twist and goal limits, clipped echoes, and a tick that raises.

Floods from other processes and the servos' own watchdog are in tests/test_agent_flood.py and
tests/test_servo_watchdog_process.py; here each property is pinned in simulated time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import COMMANDS_PER_TICK, WHEELS, Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.control.supervisor import Mode
from robot_agent.wire import messages as m


@pytest.fixture
def agent(desc, world):
    clock = SimClock()
    sim = SimulatedMirrax(desc, world, clock.now)
    a = Agent(desc, sim.robot, clock)
    a.run_for(0.2)
    return a


def wheel_goals(agent: Agent) -> np.ndarray:
    return np.array([agent.servos.servos[w].goal for w in WHEELS])


class ControllerWith:
    """The agent's feedback controller with something done in its tick (a fault injected)."""

    def __init__(self, inner, during_tick) -> None:
        self._inner = inner
        self._during_tick = during_tick

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def tick(self, *args, **kwargs):
        out = self._inner.tick(*args, **kwargs)
        self._during_tick()
        return out


def drive(agent: Agent, twist, seconds: float, rate_hz: float = 20.0) -> None:
    for _ in range(round(seconds * rate_hz)):
        agent.submit("cmd_vel", m.twist(*twist))
        agent.run_for(1.0 / rate_hz)


# -- the e-stop ------------------------------------------------------------------------------------


def test_estop_zeroes_the_wheel_goals_before_the_loop_runs_again(agent):
    drive(agent, (0.3, 0.0, 0.0), 1.0)
    assert np.all(np.abs(wheel_goals(agent)) > 1.0)  # driving: about 0.3 / r_w / cos 45 rad/s
    agent.submit("estop", m.bool_msg(True))
    # no tick has run since: the arriving thread wrote the stop itself
    np.testing.assert_array_equal(wheel_goals(agent), 0.0)
    agent.run_for(0.05)
    assert agent.supervisor.mode is Mode.ESTOP and agent.status_message(agent.clock.now(), agent.supervisor.mode).estop
    agent.submit("cmd_vel", m.twist(0.3, 0.0, 0.0))
    agent.run_for(0.5)
    np.testing.assert_array_equal(wheel_goals(agent), 0.0)
    assert agent.outcome.text.startswith("refused: e-stop latched")


def test_a_stop_the_tick_did_not_see_still_holds_its_write(agent, monkeypatch):
    """The stop latches between the tick's control and its servo write: the write holds zero."""
    drive(agent, (0.3, 0.0, 0.0), 0.5)
    # latched as a Zenoh thread would, while the loop computes
    monkeypatch.setattr(agent, "controller", ControllerWith(agent.controller, lambda: agent.latch.latch("estop")))
    agent.submit("cmd_vel", m.twist(0.3, 0.0, 0.0))
    agent.tick(agent.clock.now())
    np.testing.assert_array_equal(wheel_goals(agent), 0.0)


def test_an_unreadable_estop_payload_latches_the_stop(agent):
    drive(agent, (0.2, 0.0, 0.0), 0.5)
    agent.inbox.arrived("estop", b"\x00\x01garbage", None)
    np.testing.assert_array_equal(wheel_goals(agent), 0.0)
    agent.run_for(0.05)
    status = agent.status_message(agent.clock.now(), agent.supervisor.mode)
    assert status.estop and status.mode == "estop"
    assert any("unreadable estop payload" in f for f in status.faults)


def test_reset_is_explicit_and_a_release_older_than_the_stop_is_refused(agent):
    agent.submit("estop", m.bool_msg(True))
    agent.run_for(0.05)
    agent.run_for(1.0)
    assert agent.supervisor.estop_latched  # nothing but a release ends it
    # a release arrives, then a stop arrives before the loop has applied the release
    agent.submit("estop", m.bool_msg(False))
    agent.submit("estop", m.bool_msg(True))
    agent.run_for(0.05)
    assert agent.supervisor.estop_latched
    assert agent.outcome.text.startswith("refused: an e-stop arrived after this release")
    agent.submit("cmd_mode", m.mode_command(reset=True))
    agent.run_for(0.05)
    assert not agent.supervisor.estop_latched and agent.outcome.text == "accepted"
    drive(agent, (0.2, 0.0, 0.0), 1.0)
    assert agent.odometry.body_twist()[0] == pytest.approx(0.2, rel=0.05)


# -- bounded intake --------------------------------------------------------------------------------


def test_newest_twist_wins_and_older_ones_are_dropped_not_refused(agent):
    seq0 = agent.outcome_seq
    for v in np.linspace(0.01, 0.25, 500):
        agent.submit("cmd_vel", m.twist(float(v), 0.0, 0.0))
    agent.run_for(1.0 / agent.rate_hz)
    assert agent.outcome_seq == seq0 + 1  # one outcome for the one twist applied
    drive(agent, (0.25, 0.0, 0.0), 1.0)
    assert agent.odometry.body_twist()[0] == pytest.approx(0.25, rel=0.05)


def test_a_tick_applies_at_most_its_budget_of_commands(agent):
    seq0 = agent.outcome_seq
    for _ in range(3 * COMMANDS_PER_TICK):
        agent.submit("cmd_legs", m.joint_state(["leg_1"], [9.0]))
    agent.tick(agent.clock.now())
    assert agent.outcome_seq - seq0 == COMMANDS_PER_TICK


def test_identical_refusals_are_counted_and_echoes_clipped(agent):
    name = "x" * 100_000
    for _ in range(5):
        agent.submit("cmd_legs", m.joint_state([name], [0.0]))
        agent.run_for(0.02)
    assert agent.outcome.text.startswith("refused: cmd_legs names xxx")
    assert len(agent.outcome.text) < 400
    assert agent.outcome_repeats == 4
    assert agent.status_message(agent.clock.now(), agent.supervisor.mode).outcome_repeats == 4


# -- numbers that are not commands --------------------------------------------------------------------


@pytest.mark.parametrize("vx", [1e308, 1e6, 2.0, -1e300])
def test_absurd_twists_are_refused_before_any_arithmetic(agent, vx):
    agent.submit("cmd_vel", m.twist(vx, 0.0, 0.0))
    agent.run_for(0.2)
    assert agent.outcome.command == "cmd_vel"
    assert agent.outcome.text.startswith("refused: twist v_x") and "command limit" in agent.outcome.text
    assert agent._failing is None and not agent.supervisor.estop_latched
    np.testing.assert_array_equal(wheel_goals(agent), 0.0)


def test_a_fast_but_real_twist_is_accepted_and_scaled(agent, desc):
    top = desc.limits.max_speed
    drive(agent, (1.5 * top, 0.0, 0.0), 1.0)
    assert agent.outcome.text == "accepted"
    vx = agent.odometry.body_twist()[0]
    assert 0.5 * top < vx <= top * 1.01  # scaled to the wheel limit, direction kept


def test_a_tick_that_raises_stops_the_robot_and_telemetry_goes_on(agent, monkeypatch):
    drive(agent, (0.3, 0.0, 0.0), 0.5)

    def broken():
        raise ZeroDivisionError("injected")

    monkeypatch.setattr(agent, "controller", ControllerWith(agent.controller, broken))
    agent.submit("cmd_vel", m.twist(0.3, 0.0, 0.0))
    ticks = agent.ticks
    agent.run_for(0.5)  # every one of these ticks raises inside
    assert agent.ticks == ticks + 50
    np.testing.assert_array_equal(wheel_goals(agent), 0.0)
    status = agent.status_message(agent.clock.now(), agent.supervisor.mode)
    assert status.estop
    assert sum("control tick raised ZeroDivisionError: injected" in f for f in status.faults) == 1
    monkeypatch.undo()
    agent.submit("estop", m.bool_msg(False))
    drive(agent, (0.2, 0.0, 0.0), 1.0)
    assert agent.odometry.body_twist()[0] == pytest.approx(0.2, rel=0.05)


# -- goals ---------------------------------------------------------------------------------------------


def start_goal(agent: Agent, dx: float) -> None:
    x = agent.x
    agent.submit("cmd_goal", m.pose_stamped(0.0, "odom", x[0] + dx, x[1], 0.0, x[2]))
    agent.run_for(0.5)
    assert agent.outcome.text == "accepted" and agent.tracker is not None


@pytest.mark.parametrize(
    "cancel",
    [
        lambda a: a.submit("cmd_vel", m.twist(0.0, 0.0, 0.0)),
        lambda a: a.submit("cmd_mode", m.mode_command(cancel=True)),
        lambda a: a.submit("estop", m.bool_msg(True)),
        lambda a: a.submit("cmd_vel", m.twist(0.0, 0.1, 0.0)),
    ],
    ids=["zero twist", "cmd_mode cancel", "estop", "new twist"],
)
def test_a_goal_ends_at_once(agent, cancel):
    start_goal(agent, 1.0)
    assert agent.odometry.body_twist()[0] > 0.05
    cancel(agent)
    agent.run_for(1.0 / agent.rate_hz)
    assert agent.tracker is None
    agent.run_for(1.0)
    assert abs(agent.odometry.body_twist()[0]) < 1e-3


def test_a_goal_beyond_reach_is_refused(agent, desc):
    x = agent.x
    reach = desc.control.goal_reach_m
    for gx in (x[0] + 1e6, x[0] + reach * 1.01, 1e300):
        agent.submit("cmd_goal", m.pose_stamped(0.0, "odom", gx, x[1], 0.0, 0.0))
        agent.run_for(0.05)
        assert agent.outcome.text.startswith("refused: goal") and f"{reach:g} m" in agent.outcome.text
        assert agent.tracker is None
    start_goal(agent, reach * 0.1)  # within reach: planned (the port wall stops it, later)
    assert math.isfinite(agent.tracker.trajectory.duration)
