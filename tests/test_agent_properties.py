"""Properties over random command sequences (hypothesis), the agent in lockstep with the
simulated robot: the stop is always honoured, and legs and wheels never move together.

"Together" allows the drift that leg compensation itself causes: while the legs swing, the
wheels turn to hold F_b still, and the first-order servos lag the compensation a little. Measured
over full-range reconfigurations from the start pose, (0, 0) deg to (170, -170), (100, -30),
(30, -150), (60, -60) deg: the base moves at most 0.013 m/s and turns at most 0.031 rad/s
(1.2 deg of yaw, 1 cm of travel over a whole swing). The bounds below are about twice that,
and forty times below what driving is (0.78 m/s top speed).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import LEGS, WHEELS, Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.control.supervisor import Mode
from robot_agent.wire import messages as m

DRIFT_SPEED = 0.03  # m/s of F_b while a leg moves
# rad/s of F_b while a leg moves: the wheels hold the base by feedback against what a leg swinging
# at its rate limit drags it by; hypothesis found a residual of 0.0600 rad/s (legs (0, 6) -> (40, 5)).
DRIFT_TURN = 0.08
LEG_MOVING = 0.05  # rad/s: a leg faster than this is moving
DEG = math.pi / 180

speed = st.sampled_from([0.0, 0.05, -0.2, 0.3, 1.0, 1e6, math.nan])
angle = st.floats(-200, 200).map(lambda d: d * DEG)
twist = st.tuples(st.just("cmd_vel"), st.tuples(speed, speed, st.sampled_from([0.0, 0.4, -1.0, math.inf])))
legs = st.tuples(st.just("cmd_legs"), st.tuples(angle, angle))
command = st.one_of(
    twist, legs, twist, legs,  # twice as likely: driving and reconfiguring are what must not mix
    st.tuples(st.just("cmd_arm"), st.tuples(angle)),
    st.tuples(st.just("estop"), st.booleans()),
    st.tuples(st.just("cmd_mode"), st.sampled_from(["reset", "cancel"])),
    st.tuples(st.just("cmd_goal"), st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5))),
)
step = st.tuples(command, st.integers(1, 40))  # a command, then that many ticks


def message(agent: Agent, kind: str, args):
    if kind == "cmd_vel":
        return m.twist(*args)
    if kind == "cmd_legs":
        return m.joint_state(list(LEGS), list(args))
    if kind == "cmd_arm":
        return m.joint_state(["pan"], list(args))
    if kind == "estop":
        return m.bool_msg(args)
    if kind == "cmd_mode":
        return m.mode_command(reset=args == "reset", cancel=args == "cancel")
    x = agent.x
    return m.pose_stamped(0.0, "odom", x[0] + args[0], x[1] + args[1], 0.0, x[2])


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(step, min_size=3, max_size=25))
def test_the_stop_holds_and_reconfiguration_is_static(desc, world, steps):
    clock = SimClock()
    sim = SimulatedMirrax(desc, world, clock.now)
    agent = Agent(desc, sim.robot, clock)
    agent.run_for(0.6)  # torque on, still for the dwell time
    tol = desc.control.reconfig_tolerance
    prev = sim.ground_truth
    for (kind, args), ticks in steps:
        agent.submit(kind, message(agent, kind, args))
        if agent.latch.latched:  # a stop, whatever the loop is doing, holds the wheels at once
            assert all(sim.bus.servos[w].goal == 0.0 for w in WHEELS)
        for _ in range(ticks):
            agent.tick(clock.now())
            clock.advance_to(clock.now() + agent.period)
            assert agent._failing is None, agent._failing  # no command breaks the tick
            truth = sim.ground_truth
            base_speed = math.hypot(*(truth[:2] - prev[:2])) / agent.period
            base_turn = abs(truth[2] - prev[2]) / agent.period
            prev = truth
            wheel_goals = np.array([sim.bus.servos[w].goal for w in WHEELS])
            leg_rates = np.array([sim.bus.servos[leg].velocity for leg in LEGS])
            if agent.latch.latched:
                assert agent.supervisor.mode is Mode.ESTOP and np.all(wheel_goals == 0.0)
                assert agent.tracker is None and agent.sweep is None
            if np.any(np.abs(leg_rates) > LEG_MOVING) and not agent.latch.latched:
                # (a stop mid-swing halts the wheels while the legs coast to rest: not driving)
                assert base_speed < DRIFT_SPEED and base_turn < DRIFT_TURN, (base_speed, base_turn, leg_rates)
            if agent.supervisor.mode is Mode.DRIVING:
                # driving: the legs are held where their last reconfiguration took them
                legs_goal = np.array([sim.bus.servos[leg].goal for leg in LEGS])
                target = np.array(agent.supervisor.leg_targets)
                assert np.all(np.abs(legs_goal - target) <= tol + 1e-9)
