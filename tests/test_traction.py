"""The traction and roll model (robot_agent/model/traction.py) against closed forms and physical
checks worked out here: plate loads on a rectangle and on three contacts, the kinematic forward map,
Coulomb slip of a wheel that fights the others, the counter-torque, the roll's compliant and
tipping regimes and the straight line's tube stop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from robot_agent.model import traction as tr
from robot_agent.model.geometry import mass_properties
from robot_agent.model.kinematics import actuation_matrix, forward_map_least_squares

DEG = math.pi / 180
G = tr.STANDARD_GRAVITY
A, B = 0.3, 0.2  # a rectangle of contacts at (+-A, +-B)
RECT = np.array([[A, B], [-A, B], [-A, -B], [A, -B]])


@pytest.fixture(scope="module")
def params(desc) -> tr.TractionParams:
    return tr.TractionParams.from_description(desc)


def _no_resistance(params: tr.TractionParams) -> tr.TractionParams:
    return dataclasses.replace(params, roller_resistance=0.0, rolling_resistance=0.0, radius_per_load=0.0)


# -------------------------------------------------------------------------------- normal loads


def test_symmetric_centre_of_mass_gives_equal_loads():
    loads = tr.normal_loads(RECT, np.zeros(2), 100.0)
    np.testing.assert_allclose(loads.loads, 25.0, rtol=1e-12)
    assert not loads.tipping


@pytest.mark.parametrize("cx, cy", [(0.05, 0.0), (0.0, 0.07), (-0.1, 0.04), (0.12, -0.09)])
def test_rectangle_loads_are_linear_in_position(cx, cy):
    # equal springs under a rigid plate: N_i = W/4 (1 + cx x_i / A^2 + cy y_i / B^2), all >= 0 here
    w = 90.0
    loads = tr.normal_loads(RECT, np.array([cx, cy]), w).loads
    expected = w / 4 * (1 + cx * RECT[:, 0] / A**2 + cy * RECT[:, 1] / B**2)
    np.testing.assert_allclose(loads, expected, rtol=1e-10)


def test_loads_balance_force_and_both_moments_on_the_robot(desc, kp):
    from robot_agent.model.kinematics import wheel_positions

    for legs in ((0, 0), (45, -45), (85, -85), (75, -115)):
        phi1, phi2 = (a * DEG for a in legs)
        props = mass_properties(desc, phi1, phi2)
        contacts = wheel_positions(kp, phi1, phi2)
        weight = props.total_kg * G
        loads = tr.normal_loads(contacts, props.com[:2], weight).loads
        assert loads.sum() == pytest.approx(weight, rel=1e-12)
        # moments of the floor's reactions about the origin equal the weight's at the CoM
        np.testing.assert_allclose(loads @ contacts, weight * props.com[:2], atol=1e-9)
        assert loads.min() >= 0


def test_centre_of_mass_over_an_edge_unloads_the_far_wheels():
    loads = tr.normal_loads(RECT, np.array([0.0, B]), 80.0).loads
    np.testing.assert_allclose(loads, [40.0, 40.0, 0.0, 0.0], atol=1e-9)


def test_a_contact_that_would_pull_lifts_and_three_carry_the_load():
    # linear loads would make (-A, -B) pull; the other three then carry it as a statically
    # determinate tripod: the CoM's barycentric weights in the triangle (A,-B), (A,B), (-A,B)
    com = np.array([0.6 * A, 0.6 * B])
    w = 100.0
    loads = tr.normal_loads(RECT, com, w).loads
    tri = np.array([[A, -B], [A, B], [-A, B]])
    bary = np.linalg.solve(np.vstack([tri.T, np.ones(3)]), np.array([com[0], com[1], 1.0]))
    np.testing.assert_allclose(loads[[3, 0, 1]], w * bary, atol=1e-9)
    assert loads[2] == 0.0


def test_a_centre_of_mass_outside_the_contacts_tips():
    assert tr.normal_loads(RECT, np.array([0.0, 1.5 * B]), 50.0).tipping
    with pytest.raises(tr.TractionInputError, match="weight"):
        tr.normal_loads(RECT, np.zeros(2), -1.0)


# -------------------------------------------------------------------------------- base motion


def _rates(kp, legs, twist_body, leg_rates=(0.0, 0.0)):
    x = np.array([0.0, 0.0, 0.0, *legs])
    u = actuation_matrix(kp, x) @ np.array([*twist_body, *leg_rates])
    return u[:4], u[4:]


@pytest.mark.parametrize("legs_deg", [(0, 0), (45, -45), (85, -85), (45, -135), (30, -10)])
@pytest.mark.parametrize("twist", [(0.2, 0.0, 0.0), (0.0, -0.15, 0.0), (0.1, 0.1, 0.4), (0.0, 0.0, -0.7)])
def test_rigid_rates_on_loaded_wheels_give_the_kinematic_forward_map(kp, params, legs_deg, twist):
    legs = tuple(a * DEG for a in legs_deg)
    geom = tr.contact_geometry(kp, *legs)
    wheels, leg_rates = _rates(kp, legs, twist, (0.3, -0.2))
    loads = np.array([5.0, 40.0, 30.0, 12.0])  # unequal, all loaded
    sol = tr.solve_base_twist(geom, loads, wheels, leg_rates, _no_resistance(params))
    expected, _ = forward_map_least_squares(actuation_matrix(kp, np.array([0.0, 0.0, 0.0, *legs])),
                                            np.concatenate([wheels, leg_rates]))
    np.testing.assert_allclose(sol.twist, expected[:3], atol=1e-12)
    np.testing.assert_allclose(sol.slip, 0.0, atol=1e-12)


def test_equal_loads_keep_the_forward_map_with_the_radius_effect_on(kp, params):
    legs = (0.0, 0.0)
    wheels, leg_rates = _rates(kp, legs, (0.2, 0.1, 0.3))
    p = dataclasses.replace(params, roller_resistance=0.0)
    sol = tr.solve_base_twist(tr.contact_geometry(kp, *legs), np.full(4, 24.0), wheels, leg_rates, p)
    np.testing.assert_allclose(sol.twist, [0.2, 0.1, 0.3], atol=1e-12)


def test_one_spinning_wheel_slips_at_its_rim_speed_and_the_base_stays(kp, params):
    # three wheels held still fix the base (every three-wheel set is regular at the U), so the fourth
    # slips: its contact moves along s at -r_w sigma' (d . s) = -r_w sigma' cos(alpha)
    geom = tr.contact_geometry(kp, 0.0, 0.0)
    sigma = 3.0
    sol = tr.solve_base_twist(geom, np.full(4, 24.0), np.array([0.0, 0.0, 0.0, sigma]), np.zeros(2), params)
    np.testing.assert_allclose(sol.twist, 0.0, atol=1e-12)
    r, alpha = kp.wheel_radius, kp.alpha[3]
    assert sol.slip[3] == pytest.approx(-r * sigma * math.cos(alpha), rel=1e-12)
    # the power is the Coulomb slip's plus the rollers' resistance: mu N |slip| + c N |roll|
    roll = r * sigma * math.sin(alpha)
    expected = 24.0 * (params.friction * abs(sol.slip[3]) + params.roller_resistance * abs(roll))
    assert sol.power == pytest.approx(expected)


def test_the_lighter_side_gives_way_when_wheels_disagree(kp, params):
    # wheels 1, 2 (leg 1) ask for 0.2 m/s forward, wheels 3, 4 for standing still: the loaded pair
    # wins (equal radii here: the radius effect would slow the heavy pair by its compression)
    geom = tr.contact_geometry(kp, 0.0, 0.0)
    ahead, _ = _rates(kp, (0.0, 0.0), (0.2, 0.0, 0.0))
    rates = np.array([ahead[0], ahead[1], 0.0, 0.0])
    p = dataclasses.replace(params, radius_per_load=0.0)
    leg1_heavy = tr.solve_base_twist(geom, np.array([40.0, 40.0, 4.0, 4.0]), rates, np.zeros(2), p)
    leg2_heavy = tr.solve_base_twist(geom, np.array([4.0, 4.0, 40.0, 40.0]), rates, np.zeros(2), p)
    assert leg1_heavy.twist[0] == pytest.approx(0.2, rel=1e-9) and abs(leg1_heavy.twist[2]) < 1e-12
    assert abs(leg2_heavy.twist[0]) < 1e-12


def test_the_solution_is_the_minimum_of_the_dissipation(kp, params):
    rng = np.random.default_rng(3)
    geom = tr.contact_geometry(kp, 45 * DEG, -45 * DEG)
    for _ in range(5):
        loads = rng.uniform(1.0, 40.0, 4)
        rates, legs = rng.normal(0.0, 4.0, 4), rng.normal(0.0, 0.3, 2)
        sol = tr.solve_base_twist(geom, loads, rates, legs, params)
        assert sol.power == pytest.approx(_power(geom, loads, rates, legs, params, sol.twist), rel=1e-12)
        for delta in rng.normal(0.0, 0.05, (300, 3)):  # convex: no better point nearby means none anywhere
            assert _power(geom, loads, rates, legs, params, sol.twist + delta) >= sol.power - 1e-12


def _power(geom, loads, rates, legs, params, twist):
    """The dissipation P(xi) written out again, wheel by wheel, from the contact velocity."""
    total = 0.0
    for i in range(4):
        x, y = geom.positions[i]
        v = np.array([twist[0] - twist[2] * y, twist[1] + twist[2] * x])
        leg = (0, 0, 1, 1)[i]
        v = v - legs[leg] * geom.offsets[i] * geom.drive[i]
        r_i = geom.wheel_radius - params.radius_per_load * (loads[i] - loads.mean())
        contact = v - r_i * rates[i] * geom.drive[i]
        total += loads[i] * (params.friction * abs(contact @ geom.roller_axis[i])
                             + params.roller_resistance * abs(contact @ geom.roller_roll[i]))
    return total


def test_slip_solution_is_in_force_balance(kp, params):
    # the minimum-power motion is where the floor's friction forces balance (no inertia): the
    # holding wheels' reactions, each within mu N, close the sum of the saturated ones
    geom = tr.contact_geometry(kp, 45 * DEG, -45 * DEG)
    loads = np.array([5.2, 42.4, 42.8, 5.7])
    wheels, legs = _rates(kp, (45 * DEG, -45 * DEG), (0.0, 0.2, 0.0))
    sol = tr.solve_base_twist(geom, loads, wheels, legs, params)
    assert abs(sol.slip[0]) > 0.01  # the light outer wheel 1 gives way: sideways at (45, -45) fails
    efforts = tr.wheel_efforts(geom, loads, sol, wheels, params)
    generalized = sum(np.array([f[0], f[1], p[0] * f[1] - p[1] * f[0]])
                      for f, p in zip(efforts.forces, geom.positions, strict=True))
    np.testing.assert_allclose(generalized, 0.0, atol=1e-9)
    along_s = np.sum(efforts.forces * geom.roller_axis, axis=1)
    assert np.all(np.abs(along_s) <= params.friction * loads + 1e-9)


def test_a_load_beyond_friction_is_capped_at_what_the_floor_holds(kp, params):
    # three terms along the axes with weights 1, 2, 3: the zonotope is the box [-1, 1] x [-2, 2] x [-3, 3]
    g, w = np.eye(3), np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(tr.within_friction(g, w, np.array([0.5, -1.0, 2.0])), [0.5, -1.0, 2.0])
    np.testing.assert_allclose(tr.within_friction(g, w, np.array([10.0, 0.0, 3.0])), [0.99, 0.0, 0.297])
    # a 20 g acceleration asked of the U along x: the floor supplies a load it can hold, every
    # wheel's and roller's force within its capacity and together exactly that load, no more than
    # the crude bound sum (mu N |s_x| + c N |n_x|)
    geom = tr.contact_geometry(kp, 0.0, 0.0)
    loads = np.full(4, 24.0)
    wheels, legs = _rates(kp, (0.0, 0.0), (0.2, 0.0, 0.0))
    sol = tr.solve_base_twist(geom, loads, wheels, legs, params, np.array([20 * G * 9.8, 0.0, 0.0]))
    bound = loads @ (params.friction * np.abs(geom.roller_axis[:, 0]) + params.roller_resistance * np.abs(
        geom.roller_roll[:, 0]))
    assert 0.1 * bound < sol.load[0] < bound and sol.load[1:] == pytest.approx([0.0, 0.0], abs=1e-9)
    efforts = tr.wheel_efforts(geom, loads, sol, wheels, params)
    total = sum(np.array([f[0], f[1], p[0] * f[1] - p[1] * f[0]])
                for f, p in zip(efforts.forces, geom.positions, strict=True))
    np.testing.assert_allclose(total, sol.load, atol=1e-9)
    assert np.all(np.abs(np.sum(efforts.forces * geom.roller_axis, axis=1)) <= params.friction * loads + 1e-9)
    assert np.all(np.abs(np.sum(efforts.forces * geom.roller_roll, axis=1)) <= params.roller_resistance * loads + 1e-9)


def test_counter_torque_of_rolling_resistance_alone(kp, params):
    # driving straight along x at the straight line's neighbour (85, -85) with no roller resistance:
    # no floor force is needed, each motor holds c_rr N r_w, and their reactions -tau u sum about x
    legs = (85 * DEG, -85 * DEG)
    geom = tr.contact_geometry(kp, *legs)
    p = dataclasses.replace(params, roller_resistance=0.0, radius_per_load=0.0)
    loads = np.array([6.0, 40.0, 41.0, 7.0])
    wheels, leg_rates = _rates(kp, legs, (0.0, 0.2, 0.0))
    sol = tr.solve_base_twist(geom, loads, wheels, leg_rates, p)
    efforts = tr.wheel_efforts(geom, loads, sol, wheels, p)
    np.testing.assert_allclose(efforts.forces, 0.0, atol=1e-12)
    hub = p.rolling_resistance * loads * kp.wheel_radius * np.sign(wheels)
    np.testing.assert_allclose(efforts.torques, hub, rtol=1e-12)
    axis = np.array([1.0, 0.0])
    assert tr.counter_torque(geom.axle, efforts.torques, axis) == pytest.approx(
        -sum(hub[i] * -math.sin(legs[(0, 0, 1, 1)[i]]) for i in range(4)), rel=1e-12)


# -------------------------------------------------------------------------------- roll


def _roll_geometry(desc, params, legs_deg, lift=0.0, payload=0.0):
    phi1, phi2 = (a * DEG for a in legs_deg)
    props = mass_properties(desc, phi1, phi2, lift_rad=lift, payload_kg=payload)
    masses = [(pm.mass, pm.position) for pm in props.masses]
    return tr.roll_geometry(desc, phi1, phi2, masses, [0.0] * len(masses), params), props


def test_narrowest_direction_of_a_rectangle():
    np.testing.assert_allclose(tr.narrowest_direction(RECT), [0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(tr.narrowest_direction(RECT[:, ::-1]), [1.0, 0.0], atol=1e-12)


def test_straight_line_gravity_tube_stop_and_tipping_in_closed_form(desc, params):
    # at (90, -90) every axle and tube lies on the pivot line: gravity is m g (h sin rho - d cos rho)
    # until a tube's lower edge (tube_width / 2 out, tube_height / 2 down) meets the floor, where
    # (h_t / 2) cos rho + (w_t / 2) sin rho = r_w; then it pivots on that edge, over which the CoM
    # passes at atan2(w_t / 2, h_t / 2 + h)
    geo, props = _roll_geometry(desc, params, (90, -90))
    g = desc.geometry
    w2, h2, r = g.tube_width / 2, g.tube_height / 2, g.wheel_radius
    stop = math.asin(r / math.hypot(w2, h2)) - math.atan2(h2, w2)
    h = props.com[2]
    weight = props.total_kg * G
    for side in (geo.plus, geo.minus):
        assert side.stop_angle == pytest.approx(stop, abs=0.1 * DEG)
        assert side.tipping_angle == pytest.approx(math.atan2(w2, h2 + h), abs=0.1 * DEG)
        for rho in np.linspace(1 * DEG, stop - 1 * DEG, 7):
            d = side.margin
            assert side.gravity_moment(rho) == pytest.approx(weight * (h * math.sin(rho) - d * math.cos(rho)),
                                                             abs=1e-3)
    assert geo.stiffness == pytest.approx(0.0, abs=1e-9)  # the contacts are in one line


def test_small_moment_gives_small_static_roll(desc, params):
    # compliant regime: rho = M / (K - G'(0)), the contacts' stiffness less gravity's, both sides
    geo, _ = _roll_geometry(desc, params, (75, -75))
    for moment in (0.05, -0.05):
        side = geo.side(0.0, moment)
        slope = -(side.gravity_moment(0.5 * DEG) - side.gravity_moment(0.0)) / (0.5 * DEG)
        state = tr.RollState()
        for _ in range(300):
            state = tr.step_roll(state, geo, moment, 0.01)
        assert state.angle == pytest.approx(moment / (geo.stiffness + slope), rel=0.02)
        assert not state.lifted(geo) and abs(state.rate) < 1e-6


def test_beyond_the_preload_the_far_wheels_lift_and_a_tube_stops_the_roll(desc, params):
    geo, _ = _roll_geometry(desc, params, (85, -85))
    side = geo.plus
    state = tr.RollState()
    for _ in range(200):
        state = tr.step_roll(state, geo, 1.3 * side.preload, 0.01)
    assert state.lifted(geo) and not state.rolled_over
    assert state.angle == side.stop_angle and state.rate == 0.0  # leaning on the tube's edge
    for _ in range(300):  # let go: gravity brings it back onto all four wheels
        state = tr.step_roll(state, geo, 0.0, 0.01)
    assert abs(state.angle) < 0.01 * DEG and not state.lifted(geo)


def test_a_large_moment_rolls_it_over_and_it_stays_over(desc, params):
    geo, _ = _roll_geometry(desc, params, (85, -85))
    state = tr.RollState()
    for _ in range(100):
        state = tr.step_roll(state, geo, -20.0, 0.01)
    assert state.rolled_over and state.angle == pytest.approx(-90 * DEG)
    assert tr.step_roll(state, geo, 20.0, 0.01) == state


def test_the_raised_arm_lowers_the_tipping_angle_and_softens_the_roll(desc, params):
    low, _ = _roll_geometry(desc, params, (85, -95))
    high, props = _roll_geometry(desc, params, (85, -95), lift=90 * DEG, payload=desc.masses.max_payload)
    assert props.com[2] > 0.04
    assert high.plus.tipping_angle < low.plus.tipping_angle - 5 * DEG
    # gravity's restoring moment just past lift-off is smaller with the CoM up
    assert high.plus.gravity_moment(5 * DEG) > low.plus.gravity_moment(5 * DEG)


def test_bad_roll_input_is_refused(desc, params):
    geo, _ = _roll_geometry(desc, params, (70, -70))
    with pytest.raises(tr.TractionInputError, match="moment"):
        tr.step_roll(tr.RollState(), geo, math.nan, 0.01)
    with pytest.raises(tr.TractionInputError, match="loads"):
        tr.solve_base_twist(tr.contact_geometry(tr.KinematicParams.from_description(desc), 0.0, 0.0),
                            np.array([1.0, -1.0, 1.0, 1.0]), np.zeros(4), np.zeros(2), params)
