"""Velocity kinematics against the appendix's closed form and an independent numerical derivation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.description import load_description
from robot_agent.model.kinematics import (
    KinematicParams,
    UnrealisableInput,
    actuation_matrix,
    forward_map,
    geometric_centre,
    roller_jacobian,
    wheel_jacobian,
    wheel_positions,
)

RNG = np.random.default_rng(20261214)


def random_states(desc, n):
    lim1, lim2 = desc.limits.legs
    return [
        np.array(
            [
                *RNG.uniform(-2, 2, 2),
                RNG.uniform(-math.pi, math.pi),
                RNG.uniform(lim1.lo, lim1.hi),
                RNG.uniform(lim2.lo, lim2.hi),
            ]
        )
        for _ in range(n)
    ]


def appendix_dw(desc, x):
    """The appendix's D_w, typed in from the paper, with E = diag(1 / (r_w cos alpha_i))."""
    g = desc.geometry
    l1, l2, l3 = g.l1, g.l2, g.l3
    al = [math.radians(a) for a in g.roller_angles_deg]
    th, p1, p2 = x[2], x[3], x[4]
    phi = [p1, p1, p2, p2]
    a = [al[i] + phi[i] + th for i in range(4)]
    b = [al[i] + phi[i] for i in range(4)]
    c, s = math.cos, math.sin
    m = np.array(
        [
            [c(a[0]), s(a[0]), -l1 * s(b[0]) - l3 * c(al[0]), -l3 * c(al[0]), 0],
            [c(a[1]), s(a[1]), -l1 * s(b[1]) - l2 * c(al[1]), -l2 * c(al[1]), 0],
            [c(a[2]), s(a[2]), l1 * s(b[2]) - l2 * c(al[2]), 0, -l2 * c(al[2])],
            [c(a[3]), s(a[3]), l1 * s(b[3]) - l3 * c(al[3]), 0, -l3 * c(al[3])],
        ]
    )
    e = np.diag([1 / (g.wheel_radius * c(al[i])) for i in range(4)])
    return e @ m


def test_dw_matches_appendix_closed_form(desc, kp):
    for x in random_states(desc, 200):
        np.testing.assert_allclose(wheel_jacobian(kp, x), appendix_dw(desc, x), atol=1e-12)


def inertial_wheel_frames(kp, x):
    """Wheel centres, drive and axle directions in F_I, from positions only (no Jacobian)."""
    th = x[2]
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    p = x[:2] + wheel_positions(kp, x[3], x[4]) @ rot.T
    phis = np.array([x[3], x[3], x[4], x[4]]) + th
    drive = np.stack([np.cos(phis), np.sin(phis)], axis=1)
    return p, drive, phis


def numeric_rates(kp, x, xdot, h=1e-7):
    """sigma' and psi' from finite differences of the wheel centres and the contact constraints.

    Contact velocity v_c = v - r_w sigma' d; the roller axis s (at alpha from d) cannot slip:
    v_c . s = 0; the roller turns with the velocity across its axis: v_c . r = r_r psi'.
    """
    p0, d, phis = inertial_wheel_frames(kp, x)
    p1, _, _ = inertial_wheel_frames(kp, x + h * xdot)
    pm, _, _ = inertial_wheel_frames(kp, x - h * xdot)
    v = (p1 - pm) / (2 * h)
    sigma, psi = np.zeros(4), np.zeros(4)
    for i in range(4):
        ang = phis[i] + kp.alpha[i]
        s = np.array([math.cos(ang), math.sin(ang)])
        r = np.array([math.sin(ang), -math.cos(ang)])
        sigma[i] = (v[i] @ s) / (kp.wheel_radius * (d[i] @ s))
        vc = v[i] - kp.wheel_radius * sigma[i] * d[i]
        psi[i] = (vc @ r) / kp.roller_radius
    return sigma, psi


def test_dw_and_dr_match_numerical_derivation(desc, kp):
    for x in random_states(desc, 50):
        xdot = RNG.normal(size=5)
        sigma, psi = numeric_rates(kp, x, xdot)
        np.testing.assert_allclose(wheel_jacobian(kp, x) @ xdot, sigma, atol=1e-5)
        np.testing.assert_allclose(roller_jacobian(kp, x) @ xdot, psi, atol=1e-4)


def test_appendix_dr_is_not_the_rolling_constraint(desc, kp):
    """The printed D_r omits the wheel term of v_c: it disagrees with the constraint (documented)."""
    x = np.array([0.0, 0.0, 0.0, 0.3, -0.4])
    xdot = np.array([0.2, 0.1, 0.0, 0.0, 0.0])
    _, psi = numeric_rates(kp, x, xdot)
    g = desc.geometry
    al = math.radians(g.roller_angles_deg[0])
    a = al + x[3]
    printed_row1 = np.array([math.sin(a), -math.cos(a)]) / g.roller_radius
    assert abs(printed_row1 @ xdot[:2] - psi[0]) > 1.0
    assert roller_jacobian(kp, x)[0] @ xdot == pytest.approx(psi[0], abs=1e-4)


def test_pure_forward_motion_turns_all_wheels_equally(desc, kp):
    x = np.zeros(5)
    rates = wheel_jacobian(kp, x) @ np.array([0.3, 0, 0, 0, 0])
    # at the U every wheel drives along +x: rim speed 0.3 m/s
    np.testing.assert_allclose(np.abs(rates), 0.3 / desc.geometry.wheel_radius, rtol=1e-12)
    np.testing.assert_allclose(rates, rates[0])


def test_leg_turning_with_base_still_does_not_drag(desc, kp):
    """phi_1' alone: wheels 1, 2 roll at l phi' / r_w, the contact points do not slide, rollers still."""
    g = desc.geometry
    for x in random_states(desc, 20):
        xdot = np.array([0, 0, 0, 0.7, 0])
        rates = wheel_jacobian(kp, x) @ xdot
        np.testing.assert_allclose(rates[:2], [-g.l3 * 0.7 / g.wheel_radius, -g.l2 * 0.7 / g.wheel_radius], rtol=1e-12)
        np.testing.assert_allclose(rates[2:], 0, atol=1e-15)
        np.testing.assert_allclose(roller_jacobian(kp, x) @ xdot, 0, atol=1e-12)
        # the contact point of wheel 1 has zero velocity
        p0, d, _ = inertial_wheel_frames(kp, x)
        p1, _, _ = inertial_wheel_frames(kp, x + 1e-7 * xdot)
        v = (p1 - p0) / 1e-7
        np.testing.assert_allclose(v[0] - g.wheel_radius * rates[0] * d[0], 0, atol=1e-6)


def test_pinv_a_times_a_is_identity(desc, kp):
    for x in random_states(desc, 100):
        a = actuation_matrix(kp, x)
        assert a.shape == (6, 5)
        np.testing.assert_allclose(a[4:], np.hstack([np.zeros((2, 3)), np.eye(2)]))
        np.testing.assert_allclose(np.linalg.pinv(a) @ a, np.eye(5), atol=1e-10)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=5, max_size=5),
    st.floats(-math.pi, math.pi),
    st.floats(-0.1, 3.2),
    st.floats(-3.2, 0.1),
)
def test_forward_map_inverts_a(xdot, theta, phi1, phi2):
    kp = KinematicParams.from_description(load_description())
    x = np.array([0.0, 0.0, theta, phi1, phi2])
    a = actuation_matrix(kp, x)
    np.testing.assert_allclose(forward_map(a, a @ np.array(xdot)), xdot, atol=1e-9)


def test_forward_map_refuses_unrealisable_input(kp):
    a = actuation_matrix(kp, np.zeros(5))
    u = np.array([5.0, 0, 0, 0, 0, 0])  # one wheel alone: the others would have to slip
    with pytest.raises(UnrealisableInput, match="not in the range of A"):
        forward_map(a, u)
    with pytest.raises(UnrealisableInput, match="NaN"):
        forward_map(a, np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="6 entries"):
        forward_map(a, np.zeros(5))


def test_centre_frame_turns_about_the_geometric_centre(desc, kp):
    """theta' about F_r equals theta' about F_b plus the translation that keeps F_r still."""
    for x in random_states(desc, 30):
        w = 0.8
        c = geometric_centre(kp, x[3], x[4])
        rot = np.array([[math.cos(x[2]), -math.sin(x[2])], [math.sin(x[2]), math.cos(x[2])]])
        v_b = rot @ (w * np.array([c[1], -c[0]]))  # w e_z x (p_b - p_r), in F_I
        about_r = wheel_jacobian(kp, x, "centre") @ np.array([0, 0, w, 0, 0])
        about_b = wheel_jacobian(kp, x, "base") @ np.array([v_b[0], v_b[1], w, 0, 0])
        np.testing.assert_allclose(about_r, about_b, atol=1e-12)
        # and the two frames agree on translation and leg columns
        np.testing.assert_allclose(
            wheel_jacobian(kp, x, "centre")[:, [0, 1, 3, 4]], wheel_jacobian(kp, x)[:, [0, 1, 3, 4]]
        )


def test_wheel_positions_at_the_u(desc, kp):
    g = desc.geometry
    p = wheel_positions(kp, 0.0, 0.0)
    np.testing.assert_allclose(p, [[-g.l1, g.l3], [-g.l1, g.l2], [g.l1, g.l2], [g.l1, g.l3]], atol=1e-15)
    p = wheel_positions(kp, math.pi / 2, -math.pi / 2)  # straight line: wheels along x
    np.testing.assert_allclose(p[:, 0], [-g.l1 - g.l3, -g.l1 - g.l2, g.l1 + g.l2, g.l1 + g.l3], atol=1e-15)
    np.testing.assert_allclose(geometric_centre(kp, 0, 0), [0, (g.l2 + g.l3) / 2])
    with pytest.raises(ValueError, match="frame"):
        wheel_jacobian(kp, np.zeros(5), "wheel")
