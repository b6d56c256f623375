"""Supervisor output -> actuator rates: the whole teleoperation tick."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.control import FeedbackController, Mode, Supervisor, control_step
from robot_agent.description import load_description
from robot_agent.model.kinematics import KinematicParams, actuation_matrix

DESC = load_description()
CTRL = FeedbackController.from_description(DESC)
STILL = (0.0, 0.0, 0.0, 0.0)
LEGS = (0.0, 0.0)  # the U, where pure v_x turns every wheel at v_x / r_w


def idle() -> Supervisor:
    sup = Supervisor.from_description(DESC)
    sup.tick(0.0, STILL, LEGS)
    assert sup.tick(DESC.control.stationary_dwell_s, STILL, LEGS).mode is Mode.IDLE
    return sup


def test_driving_forward_turns_every_wheel_at_v_over_r():
    sup = idle()
    t = DESC.control.stationary_dwell_s
    sup.command_twist(t, 0.2, 0.0, 0.0)
    out = sup.tick(t + 0.01, STILL, LEGS)
    cmd = control_step(CTRL, out, (1.0, 2.0, 0.0, *LEGS))
    assert cmd.beta == 1.0
    np.testing.assert_allclose(cmd.u, [0.2 / DESC.geometry.wheel_radius] * 4 + [0, 0], rtol=1e-12, atol=1e-15)


def test_too_fast_a_twist_is_scaled_to_the_wheel_limit():
    sup = idle()
    t = DESC.control.stationary_dwell_s
    sup.command_twist(t, 2.0 * DESC.limits.max_speed, 0.0, 0.0)
    cmd = control_step(CTRL, sup.tick(t + 0.01, STILL, LEGS), (0.0, 0.0, 0.0, *LEGS))
    assert cmd.beta == pytest.approx(0.5, rel=1e-12)
    np.testing.assert_allclose(cmd.u[:4], DESC.wheel_rate_limit, rtol=1e-12)


def test_reconfiguring_moves_the_legs_and_the_wheels_that_carry_them():
    # Static base, leg 1 0.1 rad short of its target: phi_1' = K_p * 0.1 and wheels 1, 2 turn
    # with it (the A leg column), wheels 3, 4 stay still.
    sup = idle()
    t = DESC.control.stationary_dwell_s
    assert sup.command_legs(t, 0.1, 0.0).accepted
    out = sup.tick(t + 0.01, STILL, LEGS)
    x = (0.0, 0.0, 0.0, *LEGS)
    cmd = control_step(CTRL, out, x)
    rate = DESC.control.kp[3] * 0.1
    expected = actuation_matrix(KinematicParams.from_description(DESC), np.array(x)) @ [0, 0, 0, rate, 0]
    np.testing.assert_allclose(cmd.u, expected, rtol=1e-12, atol=1e-15)
    assert cmd.u[0] != 0 and cmd.u[1] != 0 and cmd.u[2] == 0 and cmd.u[3] == 0


def test_estop_commands_all_zero():
    sup = idle()
    t = DESC.control.stationary_dwell_s
    sup.command_twist(t, 0.3, 0.0, 0.5)
    sup.estop()
    cmd = control_step(CTRL, sup.tick(t + 0.01, STILL, LEGS), (0.0, 0.0, 0.0, 0.3, -0.3))
    assert not cmd.u.any()
