"""Minimum-snap/jerk 5D trajectories and the paper's time-scaling feasibility loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial
from numpy.polynomial.legendre import leggauss

from robot_agent.control.trajectory import (
    Trajectory,
    TrajectoryConfig,
    TrajectoryError,
    first_guess_times,
    plan_trajectory,
)
from robot_agent.description import load_description
from robot_agent.model.frames import wrap_angle
from robot_agent.model.kinematics import KinematicParams, actuation_matrix

DESC = load_description()
PARAMS = KinematicParams.from_description(DESC)
CONFIG = TrajectoryConfig.from_description(DESC)
U_LIM = np.array(DESC.actuator_limits)
MAX_SPEED = DESC.limits.max_speed
MARGIN = DESC.control.trajectory_margin

# Closed forms of the rest-to-rest single segment s(tau) from 0 to 1 (textbook polynomials):
SNAP_POLY = Polynomial([0, 0, 0, 0, 35, -84, 70, -20])  # peak s' = 35 / 16 at tau = 1/2
JERK_POLY = Polynomial([0, 0, 0, 10, -15, 6])  # peak s' = 15 / 8

WAYPOINTS = np.array(
    [
        [0.0, 0.0, 0.0, 0.2, -0.2],
        [0.5, 0.3, 1.0, 0.6, -0.4],
        [1.2, 0.1, 2.5, 0.9, -0.9],
        [1.5, -0.2, -2.8, 0.5, -0.5],  # theta 2.5 -> -2.8 is +0.98 rad the short way
    ]
)


def segment_poly(traj: Trajectory, k: int, dim: int) -> Polynomial:
    """Segment k of dimension dim as a polynomial in t - t_k (from the stored tau coefficients)."""
    seg = traj.segment_times[k]
    coef = traj.coefficients[k, :, dim]
    return Polynomial(coef / seg ** np.arange(len(coef)))


def sampled_rates(traj: Trajectory, n: int = 1501) -> np.ndarray:
    """|u_v| at n uniform times, with the kinematics' own actuation_matrix (not the fast path)."""
    out = []
    for t in np.linspace(0.0, traj.duration, n):
        x, xdot = traj.sample(float(t))
        out.append(np.abs(actuation_matrix(PARAMS, x) @ xdot))
    return np.array(out)


# --- the polynomials -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("derivative", "closed_form", "peak"), [("snap", SNAP_POLY, 35 / 16), ("jerk", JERK_POLY, 15 / 8)]
)
def test_single_segment_matches_the_closed_form(derivative, closed_form, peak):
    d, seg_time = 0.8, 4.0
    traj = plan_trajectory([[0, 0, 0, 0, 0], [d, 0, 0, 0, 0]], CONFIG, segment_times=[seg_time], derivative=derivative)
    assert traj.scaling.iterations == 0 and traj.duration == seg_time
    for tau in (0.0, 0.1, 0.25, 0.5, 0.8, 1.0):
        x, xdot = traj.sample(tau * seg_time)
        assert x[0] == pytest.approx(d * closed_form(tau), abs=1e-12)
        assert xdot[0] == pytest.approx(d * closed_form.deriv()(tau) / seg_time, abs=1e-12)
        np.testing.assert_allclose(x[1:], 0, atol=1e-15)
    assert traj.sample(seg_time / 2)[1][0] == pytest.approx(peak * d / seg_time, rel=1e-12)


@pytest.mark.parametrize("derivative", ["snap", "jerk"])
def test_passes_through_waypoints_at_knots_and_starts_and_ends_at_rest(derivative):
    traj = plan_trajectory(WAYPOINTS, CONFIG, derivative=derivative)
    r = traj.derivative_order
    assert len(traj.knot_times) == len(WAYPOINTS)
    for k, t in enumerate(traj.knot_times):
        x = traj.sample(float(t))[0]
        np.testing.assert_allclose(np.delete(x, 2), np.delete(WAYPOINTS[k], 2), atol=1e-9)
        assert wrap_angle(x[2] - WAYPOINTS[k, 2]) == pytest.approx(0.0, abs=1e-9)
    for m in range(1, r):  # velocity .. (r-1)th derivative zero at both ends
        np.testing.assert_allclose(traj.derivative(0.0, m), 0, atol=1e-9)
        np.testing.assert_allclose(traj.derivative(traj.duration, m), 0, atol=1e-9)


@pytest.mark.parametrize("derivative", ["snap", "jerk"])
def test_interior_knots_are_c_2r_minus_2(derivative):
    traj = plan_trajectory(WAYPOINTS, CONFIG, derivative=derivative)
    r = traj.derivative_order
    seg = traj.segment_times
    for k in range(len(seg) - 1):
        for dim in range(5):
            left, right = segment_poly(traj, k, dim), segment_poly(traj, k + 1, dim)
            for m in range(0, 2 * r - 1):
                a, b = left.deriv(m)(seg[k]), right.deriv(m)(0.0)
                assert a == pytest.approx(b, rel=1e-7, abs=1e-7), (k, dim, m)


def _inner_product_with_admissible_bump(traj: Trajectory, r: int, dim: int) -> tuple[float, float, float]:
    """(<f^(r), d^(r)>, |f^(r)|, |d^(r)|) for d(t) = t^r (t - T)^r prod (t - interior knots): d is
    zero at every knot and flat to order r-1 at both ends, so f + eps d meets every constraint and
    the minimiser of int (f^(r))^2 must be orthogonal to it."""
    knots = traj.knot_times
    bump = Polynomial.fromroots([0.0] * r + [knots[-1]] * r + list(knots[1:-1]))
    nodes, weights = leggauss(24)
    inner = f_sq = d_sq = 0.0
    for k in range(len(knots) - 1):
        seg = knots[k + 1] - knots[k]
        t_local = (nodes + 1) / 2 * seg
        w = weights * seg / 2
        f_r = segment_poly(traj, k, dim).deriv(r)(t_local)
        d_r = bump.deriv(r)(knots[k] + t_local)
        inner += float(np.sum(w * f_r * d_r))
        f_sq += float(np.sum(w * f_r**2))
        d_sq += float(np.sum(w * d_r**2))
    return inner, math.sqrt(f_sq), math.sqrt(d_sq)


@pytest.mark.parametrize("derivative", ["snap", "jerk"])
def test_is_the_minimum_of_the_derivative_cost(derivative):
    traj = plan_trajectory(WAYPOINTS, CONFIG, derivative=derivative)
    for dim in range(5):
        inner, f_norm, d_norm = _inner_product_with_admissible_bump(traj, traj.derivative_order, dim)
        assert abs(inner) <= 1e-8 * f_norm * d_norm, dim


def test_the_optimality_check_can_fail():
    # The minimum-jerk trajectory is not the minimum-snap one: the snap check must reject it.
    jerk = plan_trajectory(WAYPOINTS, CONFIG, derivative="jerk")
    inner, f_norm, d_norm = _inner_product_with_admissible_bump(jerk, 4, 0)
    assert abs(inner) > 1e-3 * f_norm * d_norm


def test_theta_turns_the_short_way():
    traj = plan_trajectory([[0, 0, 3.0, 0, 0], [0, 0, -3.0, 0, 0]], CONFIG)
    assert traj.waypoints[1, 2] == pytest.approx(3.0 + (2 * math.pi - 6.0))
    thetas = [traj.sample(float(t))[0][2] for t in np.linspace(0, traj.duration, 201)]
    assert np.all(np.diff(thetas) >= -1e-12)  # monotone, increasing through pi
    assert min(thetas) == pytest.approx(3.0, abs=1e-12)
    assert max(thetas) == pytest.approx(2 * math.pi - 3.0, abs=1e-12)


def test_outside_the_time_range_holds_the_ends_at_rest():
    traj = plan_trajectory(WAYPOINTS, CONFIG)
    x, xdot = traj.sample(-1.0)
    np.testing.assert_allclose(x, WAYPOINTS[0], atol=1e-12)
    assert not xdot.any()
    x, xdot = traj.sample(traj.duration + 5.0)
    np.testing.assert_allclose(x, traj.waypoints[-1], atol=1e-9)
    assert not xdot.any()


# --- first guess and the feasibility loop ------------------------------------------------


def test_first_guess_times_hand_worked():
    g = DESC.geometry
    wps = np.array([[0, 0, 0, 0, 0], [0.3, 0.4, 0, 0, 0], [0.3, 0.4, 1.0, 0, 0], [0.3, 0.4, 1.0, 0.9, -0.3]])
    times = first_guess_times(wps, CONFIG)
    speed = DESC.control.trajectory_speed
    expected = [0.5 / speed, 1.0 * (g.l1 + g.l3) / speed, 0.9 / DESC.limits.leg_rate]
    np.testing.assert_allclose(times, expected, rtol=1e-12)


def test_gentle_trajectory_needs_no_scaling():
    # At the nominal 0.3 m/s a 1 m min-snap segment peaks at 35/16 * 0.3 = 0.656 m/s < 0.78 m/s.
    d = 1.0
    traj = plan_trajectory([[0, 0, 0, 0, 0], [d, 0, 0, 0, 0]], CONFIG)
    assert 35 / 16 * DESC.control.trajectory_speed < MAX_SPEED
    assert traj.scaling.iterations == 0 and traj.scaling.final_scale == 1.0
    assert traj.duration == pytest.approx(d / DESC.control.trajectory_speed)


def test_aggressive_translation_scaled_once_by_the_hand_computed_factor():
    # 1 m at 1 m/s: T0 = 1 s, peak v = 35/16 m/s, every wheel at v / r_w at the U, so
    # w / w_max = (35/16) / max_speed = 2.80 and s = 2.80 + 0.05; after it, v_peak / s < max_speed.
    cfg = dataclasses.replace(CONFIG, speed=1.0)
    traj = plan_trajectory([[0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0]], cfg)
    s = (35 / 16) / MAX_SPEED + MARGIN
    assert traj.scaling.iterations == 1
    assert traj.scaling.final_scale == pytest.approx(s, rel=1e-9)
    assert traj.scaling.peak_ratios[0] == pytest.approx((35 / 16) / MAX_SPEED, rel=1e-9)
    assert traj.duration == pytest.approx(1.0 * s, rel=1e-9)
    peak = sampled_rates(traj)[:, :4].max()
    assert peak == pytest.approx((35 / 16) / s / DESC.geometry.wheel_radius, rel=1e-6)
    assert peak <= DESC.wheel_rate_limit


def test_leg_rate_limit_is_checked_the_same_way():
    # Leg 1 through 1.5 rad at the nominal leg rate: T0 = 1 s, peak phi' = 35/16 * 1.5 rad/s, so
    # the leg ratio is 35/16; its wheels see l3 * phi' / max_speed = 1.68 < 35/16: the leg binds.
    traj = plan_trajectory([[0, 0, 0, 0, 0], [0, 0, 0, 1.5, 0]], CONFIG)
    leg_ratio = 35 / 16 * 1.5 / DESC.limits.leg_rate
    assert DESC.geometry.l3 * 35 / 16 * 1.5 / MAX_SPEED < leg_ratio
    assert traj.scaling.iterations == 1
    assert traj.scaling.final_scale == pytest.approx(leg_ratio + MARGIN, rel=1e-9)
    rates = sampled_rates(traj)
    assert rates[:, 4].max() <= DESC.limits.leg_rate
    assert np.all(rates <= U_LIM)


def test_aggressive_trajectory_with_turns_and_legs_becomes_feasible():
    cfg = dataclasses.replace(CONFIG, speed=2.0)
    with pytest.raises(TrajectoryError):
        plan_trajectory(WAYPOINTS, cfg, max_iterations=0)  # infeasible as first guessed
    traj = plan_trajectory(WAYPOINTS, cfg)
    assert traj.scaling.iterations >= 1
    assert all(s > 1 + MARGIN for s in traj.scaling.factors)
    assert traj.scaling.peak_ratios[-1] <= 1.0 < traj.scaling.peak_ratios[0]
    assert np.all(sampled_rates(traj) <= U_LIM)


def test_cannot_be_made_feasible_is_a_clear_error():
    cfg = dataclasses.replace(CONFIG, speed=1.0)
    with pytest.raises(TrajectoryError, match=r"wheel \d rate limit after 0 time scalings") as err:
        plan_trajectory([[0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0]], cfg, max_iterations=0)
    assert "\n" not in str(err.value)


# --- refused inputs ----------------------------------------------------------------------


def test_bad_waypoints_are_refused():
    with pytest.raises(TrajectoryError, match="n >= 2"):
        plan_trajectory([[0, 0, 0, 0, 0]], CONFIG)
    with pytest.raises(TrajectoryError, match="NaN"):
        plan_trajectory([[0, 0, 0, 0, 0], [float("nan"), 0, 0, 0, 0]], CONFIG)
    with pytest.raises(TrajectoryError, match="same configuration"):
        plan_trajectory([[0, 0, 0, 0, 0], [0, 0, 2 * math.pi, 0, 0]], CONFIG)
    with pytest.raises(TrajectoryError, match=r"leg 2 at 11\.5 deg is outside its joint limits \[-183\.3, 5\.7\]"):
        plan_trajectory([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0.2]], CONFIG)
    with pytest.raises(TrajectoryError, match="segment times"):
        plan_trajectory([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0]], CONFIG, segment_times=[0.0])
    with pytest.raises(ValueError, match="derivative"):
        plan_trajectory([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0]], CONFIG, derivative="crackle")  # type: ignore[arg-type]


def test_overshoot_past_a_joint_limit_is_refused():
    # Leg 1 to its upper limit and back off it in a short segment: the polynomial overshoots.
    with pytest.raises(TrajectoryError, match="overshoots leg 1's joint limits"):
        plan_trajectory([[0, 0, 0, 0, 0], [0.5, 0, 0, 3.2, 0], [1.0, 0, 0, 3.2, 0]], CONFIG)
