"""The simulated body with traction (robot_agent/sim/body.py + robot_agent/model/traction.py): off
by default, the forward map's motion when nothing resists, and the paper's qualitative results held
with numbers (Experimental Evaluation: Mass Balance, Robot Balance):

- at (45, -45) unweighted the robot cannot drive its straight line sideways; with the counter-mass,
  or in the Z shape (45, -135), it can;
- the roll grows as the legs approach the straight line, in the trapezoid and the Z series, and the
  Z rolls more than the trapezoid at the same offsets (Table II); the raised arm rolls more;
- at the U the unweighted CW and CCW squares end turned differently, and the counter-mass closes
  the gap.

Each run is the paper's loop: the feedback law at 100 Hz on the true pose, a minimum-snap
trajectory, the wheels first order (the simulated XM430), the body stepped directly.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mirrax.cli import build_parser
from mirrax.commands import CommandError
from mirrax.commands.agent import build_agent
from robot_agent.agent.clock import SimClock
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.model.geometry import counter_mass_per_leg
from robot_agent.model.traction import RollState
from robot_agent.sim.body import SimulatedBody, TractionOptions
from robot_agent.sim.tracking_run import TrackingRun, track_waypoints

DEG = math.pi / 180


def track(desc, legs, waypoints, *, traction=None, closed=True, lift=0.0) -> TrackingRun:
    """Drive (x, y, theta) waypoints by the feedback law at fixed legs (deg)."""
    return track_waypoints(desc, legs, waypoints, traction=traction, closed=closed, lift_rad=lift)


def traction(desc, **kw) -> TractionOptions:
    return TractionOptions.from_description(desc, **kw)


def sideways(length):
    return [(0.0, 0.0, 0.0), (0.0, length, 0.0)]


def diagonal(length):
    return [(0.0, 0.0, 0.0), (length / math.sqrt(2), length / math.sqrt(2), 0.0)]


def square(side, clockwise):
    pts = [(0, 0), (side, 0), (side, side), (0, side), (0, 0)]
    return [((y, x) if clockwise else (x, y)) + (0.0,) for x, y in pts]


# ------------------------------------------------------------------------------ the switch


def test_traction_is_off_by_default(desc):
    body = SimulatedBody(desc, np.zeros(5))
    body.step(0.01, np.full(4, 2.0), np.zeros(2), np.zeros(2))
    assert body.traction is None and body.roll == 0.0 and body.wheel_loads is None
    assert SimulatedMirrax(desc, _world(desc), SimClock().now).body.traction is None


def test_without_resistance_the_body_moves_as_the_forward_map(desc):
    # every wheel loaded, rates a rigid motion explains (at fixed legs the lagged wheels' rates are
    # mixtures of such rates, so still rigid), nothing resisting: the traction body's truth is the
    # forward map's, step for step, turning included
    quiet = dataclasses.replace(traction(desc).params, roller_resistance=0.0, rolling_resistance=0.0,
                                radius_per_load=0.0)
    opts = dataclasses.replace(traction(desc), params=quiet)
    waypoints = [(0.0, 0.0, 0.0), (0.3, 0.2, 0.8), (0.5, -0.1, -0.3)]
    for legs in ((0, 0), (30, -10), (45, -135)):
        plain = track(desc, legs, waypoints)
        modelled = track(desc, legs, waypoints, traction=opts)
        np.testing.assert_allclose(modelled.poses, plain.poses, atol=1e-12)
    # (While the legs move the servos' lag puts the rates slightly off every rigid motion, and the
    # minimum-power motion is not the least-squares one: through (36, -80), where wheels 2-4 are
    # nearly singular (Borisov |det| 0.065) and wheel 1 carries 3 N, they part by centimetres.)


def test_a_rolled_over_robot_no_longer_drives(desc):
    body = SimulatedBody(desc, np.zeros(5), traction=traction(desc))
    body.roll_state = RollState(90 * DEG, 0.0, True)
    body.step(0.01, np.full(4, 5.0), np.zeros(2), np.zeros(2))
    assert body.rolled_over and np.all(body.pose() == 0.0) and np.all(body.wheel_loads == 0.0)


# ------------------------------------------------------------------------------ mass balance


def test_unweighted_45_fails_its_straight_line_and_counter_mass_or_the_z_recover_it(desc):
    # paper: at (45, -45) "the robot becomes incapable of straight line motion since both the left
    # most wheels lost a sufficient amount of traction"; weighted, or in the Z (45, -135), it tracks.
    # Measured (0.5 m sideways, closed loop): unweighted 0.15 m along and 22 deg turned; the others
    # within 1.1 mm and 0.0001 deg of the goal.
    goal = np.array([0.0, 0.5])
    unweighted = track(desc, (45, -45), sideways(0.5), traction=traction(desc)).poses[-1]
    assert unweighted[1] < 0.25 and abs(unweighted[2]) > 10 * DEG
    balance = counter_mass_per_leg(desc, 45 * DEG, -45 * DEG).kg_per_leg
    for legs, kg in (((45, -45), balance), ((45, -135), 0.0)):
        end = track(desc, legs, sideways(0.5), traction=traction(desc, counter_mass_kg=kg)).poses[-1]
        assert np.linalg.norm(end[:2] - goal) < 0.003 and abs(end[2]) < 0.01 * DEG


def test_counter_mass_closes_the_gap_between_cw_and_ccw_squares(desc):
    # Borenstein's bidirectional square, which the paper cites: the unweighted U's loads differ
    # 8:1 between its inner and outer wheels, so do their rolling radii, and the CW and CCW runs
    # end turned differently (measured, 0.5 m open loop: -0.022 and +0.099 deg); equal loads
    # (the counter-mass) leave 0.003 deg between them
    def heading_gap(kg):
        ends = [track(desc, (0, 0), square(0.5, cw), closed=False,
                      traction=traction(desc, counter_mass_kg=kg)).poses[-1, 2] for cw in (False, True)]
        return abs(math.remainder(ends[1] - ends[0], math.tau))

    unweighted = heading_gap(0.0)
    weighted = heading_gap(counter_mass_per_leg(desc, 0.0, 0.0).kg_per_leg)
    assert unweighted > 0.06 * DEG
    assert weighted < 0.2 * unweighted


# ------------------------------------------------------------------------------ roll


def _max_roll(desc, legs, **kw):
    run = track(desc, legs, diagonal(0.5), traction=traction(desc, **{k: v for k, v in kw.items() if k != "lift"}),
                lift=kw.get("lift", 0.0))
    assert not run.rolled_over
    return float(np.abs(run.roll).max())


def test_roll_grows_towards_the_straight_line_and_the_z_rolls_more(desc):
    # Table II's orderings (the paper: 13.8 > 4.8 > 2.5 > 2.0 deg and 22.5 > 15.1 > 5.7 > 3.4 deg).
    # Measured here (0.5 m at 45 deg): 17.0, 5.1, 2.6, 1.7 and 14.2, 13.1, 7.3, 4.3 deg, the Z's two
    # nearest the straight line leaning on a tube (14.2 and 13.1 deg are where its tubes meet the floor)
    trapezoid = [_max_roll(desc, legs) for legs in ((85, -85), (80, -80), (75, -75), (70, -70))]
    zigzag = [_max_roll(desc, legs) for legs in ((85, -95), (80, -100), (75, -105), (70, -110))]
    for series in (trapezoid, zigzag):
        assert all(b < a for a, b in zip(series, series[1:], strict=False))
    assert all(b < 0.8 * a for a, b in zip(trapezoid, trapezoid[1:], strict=False))
    assert zigzag[2] < 0.8 * zigzag[1] and zigzag[3] < 0.8 * zigzag[2]
    for z, t in zip(zigzag[1:], trapezoid[1:], strict=True):  # 10, 15, 20 deg off the straight line
        assert z > 1.5 * t


def test_the_raised_arm_with_its_payload_rolls_more(desc):
    # measured at (75, -105): 7.3 deg lowered, 12.2 raised to 90 deg with 2 kg (its tube stop)
    lowered = _max_roll(desc, (75, -105))
    raised = _max_roll(desc, (75, -105), lift=90 * DEG, payload_kg=desc.masses.max_payload)
    assert raised > 1.3 * lowered


# ------------------------------------------------------------------------------ the agent and its command


def _world(desc):
    from robot_agent.sim.world import load_world

    return load_world(None, desc)


def test_simulated_mirrax_gives_the_body_traction_and_the_arm_lift(desc):
    sim = SimulatedMirrax(desc, _world(desc), SimClock().now, traction=traction(desc, counter_mass_kg=1.0))
    assert sim.body.traction.counter_mass_kg == 1.0
    low = sim.body.configuration(0.0, 0.0).roll.com_height
    sim.arm_lift.position = 90 * DEG
    assert sim.body.configuration(0.0, 0.0).roll.com_height > low + 0.005  # the lever's CoM went up


def test_agent_command_passes_traction_options_through(desc):
    args = build_parser().parse_args(["agent", "--sim", "--traction", "--counter-mass", "2", "--payload", "0.5"])
    agent = build_agent(args)
    opts = agent.robot.ground_truth.traction
    assert (opts.counter_mass_kg, opts.payload_kg) == (2.0, 0.5)
    assert build_agent(build_parser().parse_args(["agent", "--sim"])).robot.ground_truth.traction is None


@pytest.mark.parametrize("argv, message", [
    (["--counter-mass", "2"], "need --traction"),
    (["--traction", "--payload", "5"], "payload 5 kg is outside"),
    (["--traction", "--counter-mass", "-1"], "counter-mass -1 kg"),
])
def test_agent_command_refuses_bad_traction_options_in_one_line(argv, message):
    with pytest.raises(CommandError, match=message) as err:
        build_agent(build_parser().parse_args(["agent", "--sim", *argv]))
    assert "\n" not in str(err.value)
