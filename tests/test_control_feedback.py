"""Feedback law, the closed-form limit scaling (the paper's QP), and one control tick."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from robot_agent.control.feedback import (
    FeedbackController,
    feedback_velocity,
    scale_to_limits,
    teleop_reference,
)
from robot_agent.description import load_description
from robot_agent.model.kinematics import KinematicParams, actuation_matrix

DESC = load_description()
PARAMS = KinematicParams.from_description(DESC)
U_LIM = np.array(DESC.actuator_limits)
W_MAX = DESC.wheel_rate_limit
CTRL = FeedbackController.from_description(DESC)
AT_REST = np.zeros(5)


# --- feedback law --------------------------------------------------------------------------


def test_feedback_law_hand_worked_with_theta_wrap():
    # x_c' = x_d' + K_p (x_d - x). theta: x 3.0, x_d -3.0: the raw error -6.0 rad is the long
    # way round; wrapped it is 2 pi - 6 = +0.2832 rad (turn left through pi).
    kp = (1.0, 2.0, 3.0, 4.0, 5.0)
    x = (1.0, 2.0, 3.0, 0.5, -0.5)
    x_d = (1.1, 1.9, -3.0, 0.6, -0.7)
    xdot_d = (0.2, 0.0, 0.1, 0.0, 0.05)
    expected = [0.2 + 1 * 0.1, 0.0 + 2 * -0.1, 0.1 + 3 * (2 * math.pi - 6.0), 4 * 0.1, 0.05 + 5 * -0.2]
    np.testing.assert_allclose(feedback_velocity(x, x_d, xdot_d, kp), expected, atol=1e-12)


def test_feedback_law_uses_the_description_gains():
    x_d = (0.1, -0.2, 0.3, 0.4, -0.5)
    out = feedback_velocity(AT_REST, x_d, AT_REST, DESC.control.kp)
    np.testing.assert_allclose(out, np.array(DESC.control.kp) * np.array(x_d), atol=1e-15)


def test_leg_errors_are_not_wrapped():
    # Legs have a 190 deg range; a 3.2 rad leg error is real, not "the short way".
    out = feedback_velocity(AT_REST, (0, 0, 0, 3.2, -3.2), AT_REST, (1, 1, 1, 1, 1))
    np.testing.assert_allclose(out, [0, 0, 0, 3.2, -3.2])


def test_feedback_law_rejects_non_finite_and_bad_length():
    with pytest.raises(ValueError, match="non-finite x_d") as err:
        feedback_velocity(AT_REST, (0, 0, float("nan"), 0, 0), AT_REST, DESC.control.kp)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="5 entries"):
        feedback_velocity(AT_REST, (0, 0, 0), AT_REST, DESC.control.kp)


# --- scaling: hand-worked ------------------------------------------------------------------


def test_scaling_pure_translation_hand_worked():
    # At the U with theta = 0 every wheel turns at v_x / r_w, so 2 m/s needs beta = max_speed / 2.
    a = actuation_matrix(PARAMS, AT_REST)
    out = scale_to_limits(a, np.array([2.0, 0, 0, 0, 0]), U_LIM)
    assert out.beta == pytest.approx(DESC.limits.max_speed / 2.0, rel=1e-12)
    np.testing.assert_allclose(out.xdot, [DESC.limits.max_speed, 0, 0, 0, 0], rtol=1e-12)
    np.testing.assert_allclose(out.u, [W_MAX] * 4 + [0, 0], rtol=1e-12)
    assert out.limiting in range(4)


def test_scaling_leg_rate_binds_before_its_wheels():
    # phi_1' = 3 rad/s: leg limit gives beta = leg_rate / 3; wheel 1 (l3 / r_w * 3 rad/s) allows
    # max_speed / (3 l3), which is larger here, so leg 1 (index 4) sets beta.
    a = actuation_matrix(PARAMS, AT_REST)
    leg_beta = DESC.limits.leg_rate / 3.0
    wheel_beta = DESC.limits.max_speed / (3.0 * DESC.geometry.l3)
    assert leg_beta < wheel_beta
    out = scale_to_limits(a, np.array([0, 0, 0, 3.0, 0]), U_LIM)
    assert out.beta == pytest.approx(leg_beta, rel=1e-12)
    assert out.limiting == 4
    assert out.u[4] == DESC.limits.leg_rate


def test_scaling_feasible_and_zero_commands_keep_beta_one():
    a = actuation_matrix(PARAMS, AT_REST)
    out = scale_to_limits(a, np.array([0.1, 0.0, 0.0, 0.0, 0.0]), U_LIM)
    assert out.beta == 1.0 and out.limiting is None
    np.testing.assert_array_equal(out.xdot, [0.1, 0, 0, 0, 0])
    zero = scale_to_limits(a, np.zeros(5), U_LIM)
    assert zero.beta == 1.0 and not zero.u.any()
    # an all-zero matrix (all rows zero) never binds
    assert scale_to_limits(np.zeros((6, 5)), np.ones(5) * 100, U_LIM).beta == 1.0


def test_scaling_rejects_non_finite_and_bad_shapes():
    a = actuation_matrix(PARAMS, AT_REST)
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="non-finite") as err:
            scale_to_limits(a, np.array([bad, 0, 0, 0, 0]), U_LIM)
        assert "\n" not in str(err.value)
    a_bad = a.copy()
    a_bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="actuation matrix"):
        scale_to_limits(a_bad, np.ones(5), U_LIM)
    with pytest.raises(ValueError, match="positive"):
        scale_to_limits(a, np.ones(5), np.zeros(6))
    with pytest.raises(ValueError, match="shapes"):
        scale_to_limits(a, np.ones(4), U_LIM)


# --- scaling: properties -------------------------------------------------------------------

finite = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
states = st.tuples(finite, finite, st.floats(-7, 7), st.floats(-0.1, 3.2), st.floats(-3.2, 0.1))


@st.composite
def problems(draw):
    """(A, x_c', u_lim): the robot's own A at a random x, or a random matrix with zero rows."""
    if draw(st.booleans()):
        a = actuation_matrix(PARAMS, np.array(draw(states)))
        lim = U_LIM
    else:
        a = draw(hnp.arrays(float, (6, 5), elements=st.floats(-20, 20)))
        for i in draw(st.sets(st.integers(0, 5), max_size=3)):
            a[i] = 0.0
        lim = draw(hnp.arrays(float, (6,), elements=st.floats(0.01, 20)))
    xdot_c = draw(hnp.arrays(float, (5,), elements=st.one_of(st.just(0.0), finite)))
    return a, xdot_c, lim


@settings(max_examples=500, deadline=None)
@given(problems())
def test_scaling_never_exceeds_keeps_direction_and_is_maximal(problem):
    a, xdot_c, lim = problem
    out = scale_to_limits(a, xdot_c, lim)
    raw = a @ xdot_c
    assert 0.0 < out.beta <= 1.0
    assert np.all(np.abs(out.u) <= lim)  # never exceeds, exactly
    np.testing.assert_array_equal(out.xdot, out.beta * xdot_c)  # parallel, same sign
    np.testing.assert_allclose(out.u, a @ out.xdot, rtol=1e-12, atol=1e-12 * np.abs(raw).max(initial=1.0))
    if np.all(np.abs(raw) <= lim):
        assert out.beta == 1.0 and out.limiting is None
    else:
        i = out.limiting
        assert i is not None and abs(out.u[i]) == lim[i]  # at least one actuator exactly at its limit
        # maximal: any larger beta breaks a limit (the QP's optimum along x_c')
        assert np.any(np.abs(out.beta * (1 + 1e-9) * raw) > lim)


@settings(max_examples=300, deadline=None)
@given(states, states, hnp.arrays(float, (5,), elements=st.floats(-3, 3)), st.sampled_from(["base", "centre"]))
def test_controller_tick_agrees_with_reference_path(x, x_d, xdot_d, frame):
    ctrl = FeedbackController.from_description(DESC, frame)
    reference = scale_to_limits(
        actuation_matrix(PARAMS, np.array(x), frame), feedback_velocity(x, x_d, xdot_d, DESC.control.kp), U_LIM
    )
    out = ctrl.tick(x, x_d, xdot_d)
    assert out.beta == pytest.approx(reference.beta, rel=1e-12)
    np.testing.assert_allclose(out.xdot, reference.xdot, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.u, reference.u, rtol=1e-12, atol=1e-11)
    assert np.all(np.abs(out.u) <= U_LIM)


# --- one control tick ----------------------------------------------------------------------


def test_tick_hand_worked():
    # 0.5 m position error in x with K_p = 2 gives 1 m/s, i.e. 1 / r_w at every wheel at the U;
    # scaled to the wheel limit that is beta = max_speed / (1 m/s).
    x_d = (0.5, 0, 0, 0, 0)
    out = CTRL.tick(AT_REST, x_d, AT_REST)
    v = DESC.control.kp[0] * 0.5
    assert out.beta == pytest.approx(DESC.limits.max_speed / v, rel=1e-12)
    np.testing.assert_allclose(out.u, [W_MAX] * 4 + [0, 0], rtol=1e-12)
    np.testing.assert_allclose(out.xdot, [DESC.limits.max_speed, 0, 0, 0, 0], rtol=1e-12)


def test_tick_wraps_theta():
    # heading 3.0 to -3.0: the controller turns +0.283 rad (through pi), not -6 rad.
    kp_theta = DESC.control.kp[2]
    out = CTRL.tick((0, 0, 3.0, 0, 0), (0, 0, -3.0, 0, 0), AT_REST)
    assert out.xdot[2] > 0
    assert out.xdot[2] / out.beta == pytest.approx(kp_theta * (2 * math.pi - 6.0), rel=1e-12)


def test_tick_rejects_non_finite_inputs():
    for name, args in (
        ("x", ((0, 0, float("nan"), 0, 0), AT_REST, AT_REST)),
        ("x_d", (AT_REST, (float("inf"), 0, 0, 0, 0), AT_REST)),
        ("x_d'", (AT_REST, AT_REST, (0, 0, 0, 0, float("-inf")))),
    ):
        with pytest.raises(ValueError, match=f"non-finite {name}") as err:
            CTRL.tick(*args)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="non-finite"):  # finite but overflowing
        CTRL.tick(AT_REST, (1e308, 0, 0, 0, 0), (1e308, 0, 0, 0, 0))


def test_controller_validates_its_numbers():
    with pytest.raises(ValueError, match="gains"):
        FeedbackController(CTRL.model, (1, 1, 1, 1, -1), CTRL.u_lim)
    with pytest.raises(ValueError, match="limits"):
        FeedbackController(CTRL.model, CTRL.kp, (1, 1, 1, 1, 1, 0))


def test_stopped_is_all_zero():
    out = CTRL.stopped()
    assert not out.u.any() and not out.xdot.any() and out.u.shape == (6,)


def test_teleop_reference_rotates_the_twist_into_the_inertial_frame():
    # heading +90 deg: body forward is inertial +y; body left is inertial -x.
    x = (1.0, 2.0, math.pi / 2, 0.3, -0.3)
    x_d, xdot_d = teleop_reference(x, (0.2, 0.1, 0.1), (0.35, -0.35))
    assert x_d == pytest.approx((1.0, 2.0, math.pi / 2, 0.35, -0.35))
    assert xdot_d == pytest.approx((-0.1, 0.2, 0.1, 0.0, 0.0), abs=1e-12)
    # through the law: base velocity is the twist itself, legs K_p times their error (all
    # within the limits here, so beta = 1)
    out = CTRL.tick(x, x_d, xdot_d)
    kp = DESC.control.kp
    assert np.all(np.abs(actuation_matrix(PARAMS, np.array(x)) @ out.xdot) < U_LIM)
    assert out.beta == 1.0
    np.testing.assert_allclose(out.xdot, [-0.1, 0.2, 0.1, kp[3] * 0.05, kp[4] * -0.05], atol=1e-12)
