"""The XM430-W350-T control table as data: selected by the description, whole, and checked on load."""

from __future__ import annotations

import pytest

from robot_agent.description import DescriptionError
from robot_agent.servos.dynamixel import ControlTableError, control_table_for, load_control_table
from robot_agent.servos.dynamixel.control_table import _parse


def test_the_description_selects_its_table_and_must_agree_with_it(desc) -> None:  # noqa: ANN001
    assert control_table_for(desc.servos) is load_control_table("XM430-W350-T")
    with pytest.raises(DescriptionError, match=r"servos\.model: no control table for servo model 'XM540-W270'"):
        control_table_for(desc.servos.model_copy(update={"model": "XM540-W270"}))
    with pytest.raises(DescriptionError, match=r"servos\.model_number: 1021, but a XM430-W350-T reports 1020"):
        control_table_for(desc.servos.model_copy(update={"model_number": 1021}))


def test_the_table_covers_its_registers_once() -> None:
    t = load_control_table("XM430-W350-T")
    assert t.size == 662 and len(t.registers) == 108
    assert len(t.by_address) == sum(r.size for r in t)  # no byte belongs to two registers
    assert all(t.by_address[a] is r for r in t for a in range(r.address, r.end))
    assert t.span("present_current", "present_temperature") == (126, 21)  # the driver's state block
    assert t.baud_codes[1_000_000] == 3 and t["baud_rate"].range == (0, max(t.baud_codes.values()))
    assert t["goal_velocity"].limit == "velocity_limit" and t["operating_mode"].values == {0, 1, 3, 4, 5, 16}
    assert not t["present_position"].writable and t["id"].eeprom and not t["goal_position"].eeprom
    with pytest.raises(KeyError, match="the XM430-W350-T control table has no register 'nope'"):
        t["nope"]


@pytest.mark.parametrize(
    ("ram", "message"),
    [
        ({"a": {"address": 0, "size": 3, "access": "R"}}, "register a: size must be 1, 2 or 4"),
        ({"a": {"address": 0, "size": 1, "access": "W"}}, "register a: access must be 'R' or 'RW'"),
        ({"a": {"address": 0, "size": 1, "access": "R", "unit": 1}}, "register a: unknown field 'unit'"),
        ({"a": {"address": 0, "size": 2, "access": "R"}, "b": {"address": 1, "size": 1, "access": "R"}},
         "b overlaps a at address 1"),
        ({"a": {"address": 9, "size": 2, "access": "R"}}, "a ends at 11, past the table's 10 bytes"),
        ({"a": {"address": 0, "size": 1, "access": "RW", "limit": "b"}}, r"a\.limit names no register"),
    ],
)
def test_a_malformed_table_names_the_row(ram: dict, message: str) -> None:
    with pytest.raises(ControlTableError, match=message):
        _parse("x.toml", "X", {"model": "X", "size": 10, "ram": ram})
