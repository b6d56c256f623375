"""The robot description: SPEC.md's numbers load, and a bad file names the bad field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from robot_agent.description import DEFAULT_DESCRIPTION, DescriptionError, load_description, parse_description


def test_spec_numbers(desc):
    g, m = desc.geometry, desc.masses
    assert (g.l1, g.l2, g.l3, g.wheel_radius) == (0.216, 0.1215, 0.4005, 0.0615)
    assert g.roller_angles_deg == (45.0, -45.0, 45.0, -45.0)
    assert m.total == pytest.approx(9.8)
    # SPEC section 5: 0.78 m/s at the rim of a 0.0615 m wheel
    assert desc.wheel_rate_limit == pytest.approx(0.78 / 0.0615)
    assert desc.actuator_limits[4:] == (1.5, 1.5)
    assert desc.limits.leg_1.lo == -0.1 and desc.limits.leg_2.hi == 0.1
    assert [j.id for j in desc.servos.joints] == list(range(1, 9))
    assert desc.servos.joint("leg_1").gear == pytest.approx(1 / 3)
    assert desc.servos.joint("wheel_3").gear == 3.0


def _edited(old: str, new: str) -> str:
    text = DEFAULT_DESCRIPTION.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("l3 = 0.4005", "l3 = -0.4", "geometry.l3"),
        ("l3 = 0.4005", "l3 = 'long'", "geometry.l3"),
        ("wheel = 1.15 ", "wheel_mass = 1.15 ", "masses"),  # misspelt key: wheel missing, extra key refused
        ('leg_1 = [-0.1, 3.2]', 'leg_1 = [3.2, -0.1]', "limits.leg_1"),
        ("beams = 682", "beams = 1", "sensors.lidar_front.beams"),
    ],
)
def test_bad_field_is_named(old, new, field):
    with pytest.raises(DescriptionError) as exc:
        parse_description(_edited(old, new), "robot.toml")
    msg = str(exc.value)
    assert msg.startswith("robot.toml: field '") and field in msg
    assert "\n" not in msg


def test_inner_wheel_must_be_inside():
    with pytest.raises(DescriptionError, match="l2"):
        parse_description(_edited("l2 = 0.1215", "l2 = 0.5"))


def test_not_toml_and_missing_file(tmp_path: Path):
    with pytest.raises(DescriptionError, match="not valid TOML"):
        parse_description("l1 = = 2", "x.toml")
    with pytest.raises(DescriptionError, match="cannot read"):
        load_description(tmp_path / "absent.toml")


def test_duplicate_servo_id_refused():
    text = _edited('name = "wheel_2"\nid = 2', 'name = "wheel_2"\nid = 1')
    with pytest.raises(DescriptionError, match="unique"):
        parse_description(text)


def test_loads_a_user_file(tmp_path: Path):
    path = tmp_path / "bigger.toml"
    path.write_text(_edited("wheel_radius = 0.0615", "wheel_radius = 0.07"))
    d = load_description(path)
    assert d.wheel_rate_limit == pytest.approx(0.78 / 0.07)
    assert math.isclose(load_description().geometry.wheel_radius, 0.0615)
