"""Outline, footprint width, centre of mass, support polygon and counter-mass against hand values.

The mass tests compare with a hand model written here from SPEC section 1 and the module docstring
(Table I masses; the arm's share, lever and tip from the description), not with the code's own sums.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from robot_agent.description import DEFAULT_DESCRIPTION, DescriptionError, parse_description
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


def u(phi: float) -> np.ndarray:
    return np.array([-math.sin(phi), math.cos(phi)])


def planar_moment(desc, phi1: float, phi2: float) -> np.ndarray:
    """The planar model by hand: body+arm at the F_b origin, joints, legs at mid-leg, wheels (SPEC 1)."""
    g, m = desc.geometry, desc.masses
    s = np.zeros(2)
    for j, leg_mass, d in ((np.array([-g.l1, 0.0]), m.legs[0], u(phi1)), (np.array([g.l1, 0.0]), m.legs[1], u(phi2))):
        s += m.joint * j + leg_mass * (j + g.l3 / 2 * d) + m.wheel * (2 * j + (g.l2 + g.l3) * d)
    return s


def hand_com(desc, phi1: float, phi2: float, lift: float = 0.0, payload: float = 0.0) -> np.ndarray:
    """3D CoM by hand: the planar model, plus the arm swung up from lowered, plus the payload at the tip."""
    m, arm = desc.masses, desc.arm
    reach = m.arm_com_fraction * arm.lever_length
    px, py, pz = arm.pivot
    xy = planar_moment(desc, phi1, phi2) + np.array([m.arm * reach * (math.cos(lift) - 1), 0.0])
    xy += payload * np.array([px + arm.lever_length * math.cos(lift), py])
    z = m.arm * (pz + reach * math.sin(lift) + m.arm_com_height) + payload * (pz + arm.lever_length * math.sin(lift))
    return np.append(xy, z) / (m.total + payload)


def hand_centre(desc, phi1: float, phi2: float) -> np.ndarray:
    """F_r: the joints' midpoint (the origin) plus (l2 + l3) / 4 (u1 + u2)."""
    g = desc.geometry
    return (g.l2 + g.l3) / 4 * (u(phi1) + u(phi2))


def edited(old: str, new: str):
    text = DEFAULT_DESCRIPTION.read_text()
    assert text.count(old) == 1
    return parse_description(text.replace(old, new))


CONFIGS = [(0, 0), (30, -60), (70, -110), (90, -90), (0, -90), (45, -45), (120, -10)]


@pytest.mark.parametrize(("a", "b"), CONFIGS)
def test_lowered_unloaded_com_is_the_planar_one(desc, a, b):
    phi1, phi2 = a * DEG, b * DEG
    props = geo.mass_properties(desc, phi1, phi2)
    assert props.total_kg == pytest.approx(9.8)
    np.testing.assert_allclose(props.com[:2], planar_moment(desc, phi1, phi2) / desc.masses.total, atol=1e-12)
    # lowered, only the arm is off the axle line: at pivot z + its CoM's height above the lever
    m = desc.masses
    assert props.com[2] == pytest.approx(m.arm * (desc.arm.pivot[2] + m.arm_com_height) / m.total, abs=1e-12)
    np.testing.assert_allclose(geo.centre_of_mass(geo.point_masses(desc, phi1, phi2)), props.com, atol=1e-15)


def test_centre_of_mass_at_the_u_by_hand(desc):
    g, m = desc.geometry, desc.masses
    com = geo.mass_properties(desc, 0, 0).com
    y = (sum(m.legs) * g.l3 / 2 + 2 * m.wheel * (g.l2 + g.l3)) / m.total
    x = (m.legs[1] - m.legs[0]) * g.l1 / m.total
    np.testing.assert_allclose(com[:2], [x, y], atol=1e-12)
    # paper: the CoM sits off the geometric centre at the U, laterally
    assert com[1] < (g.l2 + g.l3) / 2 - 0.1


def test_the_arm_is_part_of_body_arm_and_the_rest_lies_on_the_axle(desc):
    m = desc.masses
    props = geo.mass_properties(desc, 0.3, -0.4, lift_rad=0.5, payload_kg=1.0, counter_mass_kg=2.0)
    by_name = {pm.name: pm for pm in props.masses}
    assert by_name["body"].mass + by_name["arm"].mass == pytest.approx(m.body_arm)  # Table I: 3.1 together
    assert props.total_kg == pytest.approx(9.8 + 1.0 + 2 * 2.0)
    assert by_name["payload"].mass == 1.0 and by_name["counter_mass_2"].mass == 2.0
    on_axle = [pm for pm in props.masses if pm.name not in ("arm", "payload")]
    assert len(on_axle) == 11 and all(pm.position[2] == 0.0 for pm in on_axle)
    # the payload on the lever's end: pivot + L (cos e, 0, sin e)
    px, py, pz = desc.arm.pivot
    L = desc.arm.lever_length
    np.testing.assert_allclose(by_name["payload"].position, [px + L * math.cos(0.5), py, pz + L * math.sin(0.5)])
    # the counter-masses at the leg ends, l3 + offset out along each leg
    reach = desc.geometry.l3 + desc.geometry.counter_mass_offset
    np.testing.assert_allclose(by_name["counter_mass_2"].xy, [desc.geometry.l1, 0] + reach * u(-0.4), atol=1e-12)


@pytest.mark.parametrize("lift_deg", [15, 45, 90])
def test_raising_the_lever_moves_the_com_back_and_up(desc, lift_deg):
    m, arm = desc.masses, desc.arm
    e = lift_deg * DEG
    low = geo.mass_properties(desc, 0, 0).com
    up = geo.mass_properties(desc, 0, 0, lift_rad=e).com
    reach = m.arm_com_fraction * arm.lever_length  # the arm's CoM along the lever
    # the lever swings in the x-z plane about the pivot: back by r (1 - cos e), up by r sin e
    swing = np.array([reach * (math.cos(e) - 1), 0, reach * math.sin(e)])
    np.testing.assert_allclose(up - low, swing * m.arm / m.total, atol=1e-12)
    assert up[0] < low[0] and up[2] > low[2]
    # with the payload on the tip, both move: (m_arm f + payload) L (cos e - 1, 0, sin e) / total
    p = m.max_payload
    low_p = geo.mass_properties(desc, 0, 0, payload_kg=p).com
    up_p = geo.mass_properties(desc, 0, 0, lift_rad=e, payload_kg=p).com
    moment = (m.arm * m.arm_com_fraction + p) * arm.lever_length
    np.testing.assert_allclose(up_p - low_p, moment * np.array([math.cos(e) - 1, 0, math.sin(e)]) / (m.total + p),
                               atol=1e-12)
    np.testing.assert_allclose(up_p, hand_com(desc, 0, 0, e, p), atol=1e-12)


def test_payload_on_the_tip_shifts_the_com_by_the_levers_moment(desc):
    m, arm = desc.masses, desc.arm
    for e in (0.0, 40 * DEG, 90 * DEG):
        bare = geo.mass_properties(desc, 0.2, -0.7, lift_rad=e).com
        loaded = geo.mass_properties(desc, 0.2, -0.7, lift_rad=e, payload_kg=1.5).com
        tip = np.array(arm.pivot) + arm.lever_length * np.array([math.cos(e), 0, math.sin(e)])
        np.testing.assert_allclose(loaded, (m.total * bare + 1.5 * tip) / (m.total + 1.5), atol=1e-12)
    # lowered, the tip is lever_length ahead of the pivot: 2 kg there pulls the CoM 35.7 mm forward at the U
    com = geo.mass_properties(desc, 0, 0, payload_kg=2.0).com
    assert com[0] == pytest.approx(((m.legs[1] - m.legs[0]) * desc.geometry.l1 + 2.0 * 0.2) / 11.8, abs=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"lift_rad": -1 * DEG}, "arm lift -1.0 deg is outside its limit [0.0, 90.0] deg"),
        ({"lift_rad": 91 * DEG}, "arm lift 91.0 deg"),
        ({"lift_rad": math.nan}, "arm lift is not a finite number"),
        ({"payload_kg": -0.5}, "payload -0.5 kg is outside [0, 2] kg"),
        ({"payload_kg": 2.01}, "payload 2.01 kg"),
        ({"payload_kg": math.inf}, "payload is not a finite number"),
        ({"counter_mass_kg": -1.0}, "counter-mass -1 kg per leg must be >= 0"),
    ],
)
def test_mass_inputs_are_refused_with_the_value(desc, kwargs, needle):
    with pytest.raises(geo.MassInputError, match="^" + re.escape(needle)):
        geo.mass_properties(desc, 0, 0, **kwargs)
    with pytest.raises(ValueError):  # a ValueError subclass, as every model error
        geo.balance(desc, 0, 0, **kwargs)


def test_mass_input_limits_are_inclusive(desc):
    lim = desc.limits.arm_lift_deg
    for lift in (math.radians(lim.lo), math.radians(lim.hi)):
        geo.mass_properties(desc, 0, 0, lift_rad=lift, payload_kg=desc.masses.max_payload)
    with pytest.raises(geo.MassInputError, match="leg 2 angle"):
        geo.mass_properties(desc, 0, math.nan)


def test_description_refuses_an_arm_not_lighter_than_body_arm():
    with pytest.raises(DescriptionError, match="masses"):
        edited("\narm = 0.55", "\narm = 3.1")
    with pytest.raises(DescriptionError, match="masses.arm_com_fraction"):
        edited("arm_com_fraction = 0.91", "arm_com_fraction = 1.2")


# --- counter-mass ---------------------------------------------------------------------------


def u_counter_mass_by_hand(desc, payload: float = 0.0) -> tuple[float, float]:
    """At the U everything lies along y but the x offset: (m per leg, what is left in x) by hand."""
    g, m = desc.geometry, desc.masses
    total = m.total + payload
    s = planar_moment(desc, 0, 0)  # a payload over the pivot (y = 0) adds no y moment
    centre_y = (g.l2 + g.l3) / 2
    lever_y = 2 * (g.l3 + g.counter_mass_offset) - 2 * centre_y
    kg = (centre_y * total - s[1]) / lever_y
    return kg, s[0]


def test_counter_mass_at_the_u(desc):
    cm = geo.counter_mass_per_leg(desc, 0, 0)
    kg, sx = u_counter_mass_by_hand(desc)
    assert cm.status == "needs_mass"
    assert cm.kg_per_leg == pytest.approx(kg, abs=1e-12)
    assert cm.kg_per_leg == pytest.approx(3.0, abs=0.05)  # SPEC 4: about 3.0 kg (paper 2.72 kg for its build)
    # the legs' 0.1 kg difference at l1 leaves an x offset equal masses on the leg ends cannot touch
    assert cm.residual_m == pytest.approx(abs(sx) / (desc.masses.total + 2 * kg), abs=1e-12)
    assert "3.01 kg" in cm.reason
    # adding it puts the CoM's y on F_r, and the CoM where the residual says
    b = geo.balance(desc, 0, 0, counter_mass_kg=cm.kg_per_leg)
    assert b.com_xy[1] == pytest.approx(b.geometric_centre_xy[1], abs=1e-12)
    assert np.linalg.norm(b.com_xy - b.geometric_centre_xy) == pytest.approx(cm.residual_m, abs=1e-12)
    # there, the nearest support edges are the inner and outer wheel lines, (l3 - l2) / 2 away
    assert b.support_margin == pytest.approx((desc.geometry.l3 - desc.geometry.l2) / 2, abs=1e-12)


def test_counter_mass_with_the_full_payload(desc):
    p = desc.masses.max_payload
    kg, _ = u_counter_mass_by_hand(desc, p)
    base, _ = u_counter_mass_by_hand(desc)
    # raised to 90 deg the tip is over the pivot, as the paper's body-centred payload: 4.50 kg (paper 4.24)
    up = geo.counter_mass_per_leg(desc, 0, 0, lift_rad=90 * DEG, payload_kg=p)
    assert up.status == "needs_mass"
    assert up.kg_per_leg == pytest.approx(kg, abs=1e-9) and up.kg_per_leg == pytest.approx(4.50, abs=0.01)
    assert up.kg_per_leg - base == pytest.approx(1.49, abs=0.01)  # paper: 4.24 - 2.72 = 1.52 kg
    np.testing.assert_allclose(up.residual_m, abs(hand_com(desc, 0, 0, 90 * DEG, p)[0]) * 11.8 / (11.8 + 2 * kg))
    # lowered, the payload sits lever_length ahead: the same mass leaves it 20 mm forward of F_r
    low = geo.counter_mass_per_leg(desc, 0, 0, payload_kg=p)
    left = hand_com(desc, 0, 0, 0.0, p)[0] * 11.8 / (11.8 + 2 * kg)
    assert left == pytest.approx(0.0203, abs=1e-4)
    assert low.status == "cannot_balance" and low.kg_per_leg is None
    assert f"{kg:.2f} kg per leg would leave the CoM {left * 1e3:.1f} mm" in low.reason
    assert "not along q1 + q2 - 2c" in low.reason
    offset = hand_com(desc, 0, 0, 0.0, p)[:2] - hand_centre(desc, 0, 0)
    assert low.residual_m == pytest.approx(np.linalg.norm(offset), abs=1e-12)  # nothing added


def test_z_shape_and_straight_line_get_different_answers(desc):
    z = geo.counter_mass_per_leg(desc, 70 * DEG, -110 * DEG)
    offset = hand_com(desc, 70 * DEG, -110 * DEG)[:2] - hand_centre(desc, 70 * DEG, -110 * DEG)
    assert np.linalg.norm(offset) == pytest.approx(0.0042, abs=1e-4)  # the legs' 0.1 kg difference
    assert z.status == "balanced" and z.kg_per_leg == 0.0
    assert z.residual_m == pytest.approx(np.linalg.norm(offset), abs=1e-12)
    assert z.residual_m < geo.BALANCE_TOLERANCE_M
    line = geo.counter_mass_per_leg(desc, 90 * DEG, -90 * DEG)
    assert line.status == "cannot_balance" and line.kg_per_leg is None
    assert "one line" in line.reason
    # the U needs mass: three different answers where the old function said 0, 0 and 3.0
    assert geo.counter_mass_per_leg(desc, 0, 0).status == "needs_mass"


def test_z_shape_with_equal_legs_is_exactly_balanced_until_the_arm_rises():
    desc = edited("legs = [0.7, 0.8]", "legs = [0.75, 0.75]")
    cm = geo.counter_mass_per_leg(desc, 70 * DEG, -110 * DEG)
    # legs antiparallel and equal: every pair of masses is symmetric about the origin, which is F_r
    assert cm.status == "balanced" and cm.kg_per_leg == 0.0 and cm.residual_m < 1e-15
    # raised, the arm's CoM swings back by f L: the offset is m_arm f L / M, and with the legs
    # antiparallel (q1 + q2 = 2c) equal masses cannot move it
    m = desc.masses
    raised = geo.counter_mass_per_leg(desc, 70 * DEG, -110 * DEG, lift_rad=90 * DEG)
    expected = m.arm * m.arm_com_fraction * desc.arm.lever_length / m.total
    assert expected == pytest.approx(0.0102, abs=1e-4)
    assert expected > geo.BALANCE_TOLERANCE_M
    assert raised.status == "cannot_balance" and raised.kg_per_leg is None
    assert raised.residual_m == pytest.approx(expected, abs=1e-12)
    assert "symmetric about F_r" in raised.reason and f"{expected * 1e3:.1f} mm" in raised.reason


def test_solve_counter_mass_closed_forms():
    mounts = np.array([[-1.0, 0.5], [1.0, 0.5]])
    centre = np.array([0.0, 0.3])
    # d = q1 + q2 - 2c = (0, 0.4); a = 10 (p - c) = (0, -1): m = 0.4 / 0.16 = 2.5, CoM (2 + 2.5) / 15 = 0.3
    cm = geo.solve_counter_mass(10.0, np.array([0.0, 0.2]), mounts, centre, wheels_in_line=False)
    assert cm.status == "needs_mass" and cm.kg_per_leg == pytest.approx(2.5) and cm.residual_m == pytest.approx(0)
    # CoM beyond F_r towards the mounts: the mass would be -2.5 kg
    neg = geo.solve_counter_mass(10.0, np.array([0.0, 0.4]), mounts, centre, wheels_in_line=False)
    assert neg.status == "cannot_balance" and neg.kg_per_leg is None and "negative (-2.50 kg" in neg.reason
    assert neg.residual_m == pytest.approx(0.1)
    # an offset across d: no equal masses remove it, whatever they weigh
    across = geo.solve_counter_mass(10.0, np.array([0.05, 0.3]), mounts, centre, wheels_in_line=False)
    assert across.status == "cannot_balance" and "0.00 kg per leg would leave the CoM 50.0 mm" in across.reason
    # within the tolerance: balanced, nothing to add
    ok = geo.solve_counter_mass(10.0, np.array([0.004, 0.3]), mounts, centre, wheels_in_line=False)
    assert ok.status == "balanced" and ok.kg_per_leg == 0.0 and ok.residual_m == pytest.approx(0.004)
    # wheels in a line: no support area, even with the CoM on F_r
    line = geo.solve_counter_mass(10.0, centre, mounts, centre, wheels_in_line=True)
    assert line.status == "cannot_balance" and line.kg_per_leg is None


def test_negative_counter_mass_near_a_z_with_the_payload_ahead(desc):
    # (60, -110): 10 deg from antiparallel, d = (l3 + offset - (l2 + l3) / 2) (u1 + u2) is short and
    # points forward-left; 2 kg on the lowered lever puts the CoM ahead of F_r along it
    phi1, phi2 = 60 * DEG, -110 * DEG
    g = desc.geometry
    d = (g.l3 + g.counter_mass_offset - (g.l2 + g.l3) / 2) * (u(phi1) + u(phi2))
    offset = hand_com(desc, phi1, phi2, 0.0, 2.0)[:2] - hand_centre(desc, phi1, phi2)
    kg = -11.8 * float(offset @ d) / float(d @ d)
    assert kg < 0
    cm = geo.counter_mass_per_leg(desc, phi1, phi2, payload_kg=2.0)
    assert cm.status == "cannot_balance" and cm.kg_per_leg is None
    assert f"negative ({kg:.2f} kg per leg)" in cm.reason


def test_support_polygon_and_margin(desc):
    g = desc.geometry
    b = geo.balance(desc, 0, 0)
    assert len(b.support) == 4
    # the CoM lies between the inner wheels (y = l2) and F_r: nearest edge is the inner-wheel line
    assert b.support_margin == pytest.approx(b.com_xy[1] - g.l2, abs=1e-12)
    # straight line: the wheels are collinear and the CoM sits off that line by the leg-mass imbalance
    assert geo.balance(desc, 90 * DEG, -90 * DEG).support_margin <= 1e-12
    # the margin is the plan projection's: raising the arm lifts the CoM but at the U moves it only
    # in x, and the nearest edge (the inner-wheel line, along x) stays as far
    raised = geo.balance(desc, 0, 0, lift_rad=90 * DEG)
    assert raised.com[2] > b.com[2] + 0.005
    assert raised.support_margin == pytest.approx(b.support_margin, abs=1e-12)
    np.testing.assert_allclose(raised.com, hand_com(desc, 0, 0, 90 * DEG), atol=1e-12)


def test_signed_margin_inside_outside():
    sq = geo.convex_hull(np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float))
    assert geo.signed_margin(np.array([1.0, 0.5]), sq) == pytest.approx(0.5)
    assert geo.signed_margin(np.array([3.0, 1.0]), sq) == pytest.approx(-1.0)
    seg = np.array([[0, 0], [2, 0]], float)
    assert geo.signed_margin(np.array([1.0, 0.3]), seg) == pytest.approx(-0.3)
