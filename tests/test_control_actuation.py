"""The fast u_v = A(x) x' path agrees with kinematics.actuation_matrix, and with hand numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.control.actuation import ActuationModel
from robot_agent.description import load_description
from robot_agent.model.kinematics import KinematicParams, actuation_matrix

DESC = load_description()
PARAMS = KinematicParams.from_description(DESC)
MODELS = {frame: ActuationModel.from_description(DESC, frame) for frame in ("base", "centre")}

angles = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
coords = st.floats(-5.0, 5.0, allow_nan=False)
rates = st.floats(-3.0, 3.0, allow_nan=False)
states = st.tuples(coords, coords, angles, angles, angles)
velocities = st.tuples(rates, rates, rates, rates, rates)
frames = st.sampled_from(["base", "centre"])


@settings(max_examples=300, deadline=None)
@given(states, velocities, frames)
def test_matrix_and_rates_agree_with_actuation_matrix(x, xdot, frame):
    model = MODELS[frame]
    reference = actuation_matrix(PARAMS, np.array(x), frame)
    np.testing.assert_allclose(model.matrix(x), reference, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.rates(x, xdot), reference @ np.array(xdot), rtol=0, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(states, velocities), min_size=1, max_size=20), frames)
def test_rates_batch_agrees_row_by_row(rows, frame):
    model = MODELS[frame]
    xs = np.array([r[0] for r in rows])
    xds = np.array([r[1] for r in rows])
    expected = np.array([actuation_matrix(PARAMS, x, frame) @ xd for x, xd in zip(xs, xds, strict=True)])
    np.testing.assert_allclose(model.rates_batch(xs, xds), expected, rtol=0, atol=1e-12)


def test_hand_worked_rates_at_the_u():
    # theta = 0, legs at 0 (the U): for pure v_x every wheel turns at k cos(alpha) v_x = v_x / r_w
    # (k = 1 / (r_w cos alpha)); a leg-1 rate turns wheels 1 and 2 at -l3 / r_w and -l2 / r_w.
    g = DESC.geometry
    model = MODELS["base"]
    u = model.rates((0.0, 0.0, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0, 0.0, 0.0))
    assert u == pytest.approx((0.5 / g.wheel_radius,) * 4 + (0.0, 0.0), rel=1e-12)
    u = model.rates((0.0, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0, 0.0))
    expected = (-g.l3 / g.wheel_radius, -g.l2 / g.wheel_radius, 0.0, 0.0, 1.0, 0.0)
    assert u == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="frame"):
        ActuationModel.from_description(DESC, "world")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\(n, 5\)"):
        MODELS["base"].rates_batch(np.zeros((3, 5)), np.zeros((2, 5)))
