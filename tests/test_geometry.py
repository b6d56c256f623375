"""Outline, footprint width, centre of mass, support polygon and counter-mass against hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.model import geometry as geo

DEG = math.pi / 180


def test_footprint_width_reference_values(desc):
    g = desc.geometry
    # SPEC.md section 4: 0.4865 m at the U, 0.123 m in the straight line (fits the 150 mm port)
    assert geo.footprint_width(desc, 0, 0) == pytest.approx(0.4865, abs=1e-9)
    # by hand: outer wheel reach l3 + half the wheel width, plus half the body tube
    assert geo.footprint_width(desc, 0, 0) == pytest.approx(g.l3 + g.wheel_width / 2 + g.tube_width / 2)
    assert geo.footprint_width(desc, 90 * DEG, -90 * DEG) == pytest.approx(0.123, abs=1e-9)
    assert geo.footprint_width(desc, 90 * DEG, -90 * DEG) < 0.150


def test_footprint_narrows_towards_the_straight_line(desc):
    widths = [geo.footprint_width(desc, a * DEG, -a * DEG) for a in (0, 30, 60, 80, 90)]
    assert all(w1 > w2 for w1, w2 in zip(widths, widths[1:]))


def test_minimum_width_of_known_shapes():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    rot = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    assert geo.minimum_width(square @ rot.T) == pytest.approx(1.0)
    tri = np.array([[0, 0], [4, 0], [0, 3]], float)  # min height = 3 * 4 / 5 over the hypotenuse
    assert geo.minimum_width(tri) == pytest.approx(2.4)
    assert geo.minimum_width(np.array([[0, 0], [1, 1], [2, 2]], float)) == 0.0


def test_outline_rectangles(desc):
    rects = geo.outline(desc, 0.0, 0.0)
    assert [r.name for r in rects] == ["body", "leg_1", "leg_2", "wheel_1", "wheel_2", "wheel_3", "wheel_4"]
    w1 = rects[3]
    c = w1.corners()
    assert np.ptp(c[:, 0]) == pytest.approx(desc.geometry.wheel_length)  # drives along x at the U
    assert np.ptp(c[:, 1]) == pytest.approx(desc.geometry.wheel_width)


def test_centre_of_mass_by_hand(desc):
    g, m = desc.geometry, desc.masses
    com = geo.centre_of_mass(geo.point_masses(desc, 0, 0))
    y = (sum(m.legs) * g.l3 / 2 + 2 * m.wheel * (g.l2 + g.l3)) / m.total
    x = (m.legs[1] - m.legs[0]) * g.l1 / m.total
    np.testing.assert_allclose(com, [x, y], atol=1e-12)
    # paper: the CoM sits off the geometric centre at the U, laterally
    assert com[1] < (g.l2 + g.l3) / 2 - 0.1
    # a payload at the body centre pulls the CoM towards F_b
    assert geo.centre_of_mass(geo.point_masses(desc, 0, 0, 2.0))[1] == pytest.approx(y * m.total / (m.total + 2))
    with pytest.raises(ValueError, match="payload"):
        geo.point_masses(desc, 0, 0, -1)


def test_counter_mass_reference_and_effect(desc):
    m0 = geo.counter_mass_per_leg(desc, 0, 0)
    assert m0 == pytest.approx(3.0, abs=0.05)  # SPEC: about 3.0 kg here (paper 2.72 kg for its build)
    masses = geo.point_masses(desc, 0, 0)
    for q in geo.counter_mass_mounts(desc, 0, 0):
        masses.append(geo.PointMass("counter", m0, q))
    com = geo.centre_of_mass(masses)
    centre = geo.balance(desc, 0, 0).geometric_centre_xy
    assert com[1] == pytest.approx(centre[1], abs=1e-9)
    # a 2 kg payload needs more (paper: 4.24 kg against 2.72 kg)
    assert geo.counter_mass_per_leg(desc, 0, 0, 2.0) > m0 + 1.0
    # the Z shape balances itself (paper): with the legs opposite, the CoM is near F_r unweighted
    z = geo.balance(desc, 70 * DEG, -110 * DEG)
    u = geo.balance(desc, 0, 0)
    assert np.linalg.norm(z.com_xy - z.geometric_centre_xy) < 0.01
    assert np.linalg.norm(u.com_xy - u.geometric_centre_xy) > 0.1
    assert geo.counter_mass_per_leg(desc, 70 * DEG, -110 * DEG) == 0.0
    assert geo.counter_mass_per_leg(desc, 90 * DEG, -90 * DEG) == 0.0


def test_support_polygon_and_margin(desc):
    g = desc.geometry
    b = geo.balance(desc, 0, 0)
    assert len(b.support) == 4
    # the CoM lies between the inner wheels (y = l2) and F_r: nearest edge is the inner-wheel line
    assert b.support_margin == pytest.approx(b.com_xy[1] - g.l2, abs=1e-12)
    # straight line: the wheels are collinear and the CoM sits off that line by the leg-mass imbalance
    assert geo.balance(desc, 90 * DEG, -90 * DEG).support_margin <= 1e-12


def test_signed_margin_inside_outside():
    sq = geo.convex_hull(np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float))
    assert geo.signed_margin(np.array([1.0, 0.5]), sq) == pytest.approx(0.5)
    assert geo.signed_margin(np.array([3.0, 1.0]), sq) == pytest.approx(-1.0)
    seg = np.array([[0, 0], [2, 0]], float)
    assert geo.signed_margin(np.array([1.0, 0.3]), seg) == pytest.approx(-0.3)
