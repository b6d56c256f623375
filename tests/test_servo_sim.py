"""The simulated servo bus, the shared goal limits, and the bus URL factory."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.servos import (
    BusStatus,
    BusUrl,
    BusUrlError,
    GoalError,
    HardwareError,
    JointGoal,
    OperatingMode,
    ServoFault,
    joint_specs,
    open_bus,
    parse_bus_url,
)
from robot_agent.servos.dynamixel.servo_model import AMBIENT_TEMPERATURE_C, OVERHEAT_TEMPERATURE_C, approach, relax
from robot_agent.servos.sim import SimFault, SimServoBus

TAU = 0.05


@pytest.fixture
def sim(desc) -> SimServoBus:  # noqa: ANN001
    b = SimServoBus(desc, time_constant_s=TAU)
    assert b.set_torque(True).done == b.joints
    return b


# -- URLs ----------------------------------------------------------------------------------------


def test_parse_bus_urls() -> None:
    assert parse_bus_url("sim") == BusUrl("sim")
    assert parse_bus_url("dynamixel:/dev/ttyUSB0") == BusUrl("dynamixel", "/dev/ttyUSB0", None)
    assert parse_bus_url("dynamixel:/dev/ttyUSB0?baud=57600") == BusUrl("dynamixel", "/dev/ttyUSB0", 57600)
    assert parse_bus_url("dynamixel:///dev/serial/by-id/usb-FTDI?baud=1000000") == BusUrl(
        "dynamixel", "/dev/serial/by-id/usb-FTDI", 1000000
    )


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("", "expected 'sim' or 'dynamixel:/dev/ttyUSB0[?baud=1000000]'"),
        ("serial:/dev/ttyUSB0", "expected 'sim' or"),
        ("sim:fast", "expected 'sim' or"),
        ("dynamixel:", "no serial port path"),
        ("dynamixel:/dev/ttyUSB0?baud=fast", "baud must be a positive integer, got 'fast'"),
        ("dynamixel:/dev/ttyUSB0?baud=0", "baud must be a positive integer"),
        ("dynamixel:/dev/ttyUSB0?speed=1", "unknown option 'speed'"),
        ("dynamixel:/dev/ttyUSB0?baud", "cannot parse options"),
    ],
)
def test_bad_bus_urls_are_one_line_errors(url: str, why: str) -> None:
    with pytest.raises(BusUrlError) as info:
        parse_bus_url(url)
    assert why in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_open_bus_sim(desc) -> None:  # noqa: ANN001
    b = open_bus("sim", desc)
    assert isinstance(b, SimServoBus) and b.url == "sim"
    assert sorted(b.read_all()) == sorted(j.name for j in desc.servos.joints)
    assert b.health().status == BusStatus.OK
    b.close()
    assert b.health().status == BusStatus.CLOSED


def test_joint_specs_from_description(desc) -> None:  # noqa: ANN001
    specs = {s.name: s for s in joint_specs(desc)}
    assert [s.id for s in specs.values()] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert specs["wheel_1"].mode == OperatingMode.VELOCITY and specs["wheel_1"].gear == 3.0
    assert specs["wheel_1"].goal_hi == pytest.approx(0.78 / 0.0615) == desc.wheel_rate_limit
    assert (specs["leg_1"].goal_lo, specs["leg_1"].goal_hi) == (-0.1, 3.2)
    assert (specs["leg_2"].goal_lo, specs["leg_2"].goal_hi) == (-3.2, 0.1)
    assert specs["leg_2"].mode == OperatingMode.EXTENDED_POSITION and specs["leg_2"].rate_limit == 1.5
    assert specs["tilt"].goal_hi == pytest.approx(math.pi / 2) and specs["pan"].mode == OperatingMode.POSITION
    assert specs["pan"].rate_limit == pytest.approx(math.radians(60))
    assert "arm_lift" not in specs  # a linear actuator, not a Dynamixel


# -- dynamics ------------------------------------------------------------------------------------


def test_wheel_first_order_response(sim: SimServoBus) -> None:
    sim.write_goals({"wheel_1": 3.0})
    sim.step(TAU)
    s = sim.read_all()["wheel_1"]
    assert s.velocity == pytest.approx(3.0 * (1 - math.exp(-1)))
    assert s.position == pytest.approx(3.0 * TAU * math.exp(-1))  # 3 (t - tau (1 - e^-t/tau))
    sim.step(20 * TAU)
    assert sim.read_all()["wheel_1"].velocity == pytest.approx(3.0, abs=1e-6)
    assert sim.time == pytest.approx(21 * TAU)


def test_leg_moves_at_its_rate_limit_then_settles(sim: SimServoBus, desc) -> None:  # noqa: ANN001
    sim.write_goals([JointGoal("leg_1", 3.0)])
    sim.step(1.0)
    s = sim.read_all()["leg_1"]
    assert s.position == pytest.approx(desc.limits.leg_rate * 1.0)  # 1.5 rad: straight line at the limit
    assert s.velocity == pytest.approx(desc.limits.leg_rate)
    sim.step(1.95 - 1.0)  # linear until |error| = rate * tau
    assert sim.read_all()["leg_1"].position == pytest.approx(3.0 - 1.5 * TAU)
    sim.step(TAU)
    assert sim.read_all()["leg_1"].position == pytest.approx(3.0 - 1.5 * TAU * math.exp(-1))
    sim.step(1.0)
    assert sim.read_all()["leg_1"].position == pytest.approx(3.0, abs=1e-6)


def test_pan_rate_limit(sim: SimServoBus) -> None:
    sim.write_goals({"pan": -1.0})
    sim.step(0.5)
    assert sim.read_all()["pan"].position == pytest.approx(-math.radians(60) * 0.5)


def test_torque_off_coasts_to_rest(sim: SimServoBus) -> None:
    sim.write_goals({"wheel_2": -6.0})
    sim.step(1.0)
    sim.set_torque(False, ["wheel_2"])
    sim.step(TAU)
    assert sim.read_all()["wheel_2"].velocity == pytest.approx(-6.0 * math.exp(-1), rel=1e-6)


def test_realtime_clock_advances_by_itself(desc) -> None:  # noqa: ANN001
    now = [100.0]
    b = SimServoBus(desc, time_constant_s=TAU, clock=lambda: now[0])
    b.set_torque(True)
    b.write_goals({"wheel_3": 1.0})
    now[0] += 10 * TAU
    assert b.read_all()["wheel_3"].velocity == pytest.approx(1 - math.exp(-10))
    assert b.time == 100.0 + 10 * TAU


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-10, 10), st.floats(-10, 10), st.floats(0.01, 20), st.floats(0.001, 1), st.floats(0, 5),
)
def test_approach_never_overshoots_or_speeds(x: float, goal: float, vmax: float, tau: float, dt: float) -> None:
    x1, v = approach(x, goal, vmax, tau, dt)
    assert abs(v) <= vmax * (1 + 1e-9)
    assert min(x, goal) - 1e-9 <= x1 <= max(x, goal) + 1e-9
    assert abs(goal - x1) <= abs(goal - x) + 1e-12
    # two half steps are one step: exact, not an integrator
    xa, _ = approach(*[approach(x, goal, vmax, tau, dt / 2)[0], goal, vmax, tau, dt / 2])
    assert xa == pytest.approx(x1, abs=1e-9)


def test_relax_distance_is_the_integral() -> None:
    v, d = relax(0.0, 2.0, 0.1, 0.3)
    assert v == pytest.approx(2 * (1 - math.exp(-3)))
    assert d == pytest.approx(2 * (0.3 - 0.1 * (1 - math.exp(-3))))


# -- goals ---------------------------------------------------------------------------------------


def test_clamps_are_reported(sim: SimServoBus, desc) -> None:  # noqa: ANN001
    r = sim.write_goals({"wheel_4": 100.0, "leg_2": -4.0, "tilt": -2.0, "leg_1": 1.0})
    by = {c.joint: c for c in r.clamped}
    assert set(by) == {"wheel_4", "leg_2", "tilt"}
    assert by["wheel_4"].applied == pytest.approx(desc.wheel_rate_limit) and by["wheel_4"].requested == 100.0
    assert by["leg_2"].applied == -3.2 and by["tilt"].applied == pytest.approx(-math.pi / 2)
    assert r.sent["leg_1"] == 1.0 and r.sent["wheel_4"] == pytest.approx(12.6829, abs=1e-4)
    assert str(by["leg_2"]) == "leg_2 goal -4 rad clamped to -3.2 rad (limits [-3.2, 0.1])"
    sim.step(5.0)
    assert sim.read_all()["wheel_4"].velocity == pytest.approx(desc.wheel_rate_limit)
    assert sim.health().counters["clamps"] == 3


@pytest.mark.parametrize("bad", [math.nan, math.inf, "fast"])
def test_bad_goals_refused_nothing_applied(sim: SimServoBus, bad: object) -> None:
    sim.write_goals({"wheel_1": 1.0})
    with pytest.raises(GoalError) as info:
        sim.write_goals({"wheel_1": 2.0, "pan": bad})  # type: ignore[dict-item]
    assert "pan" in str(info.value) and "\n" not in str(info.value)
    assert sim.servos["wheel_1"].goal == 1.0
    with pytest.raises(GoalError, match="unknown servo joint 'arm_lift'"):
        sim.set_torque(True, ["arm_lift"])


# -- faults --------------------------------------------------------------------------------------


def test_overload_torque_off_until_reboot(sim: SimServoBus) -> None:
    sim.write_goals({"leg_1": 1.0})
    sim.step(0.2)
    sim.inject("leg_1", SimFault.OVERLOAD, value=2.5)
    assert not sim.servos["leg_1"].torque  # the servo shuts itself down
    s = sim.read_all()["leg_1"]
    assert s.fault == ServoFault.HARDWARE_ERROR and s.hardware_error == HardwareError.OVERLOAD
    assert s.current == 2.5
    assert sim.health().faults == ["leg_1: servo 'leg_1' (id 5): hardware error (overload); torque off until reboot"]
    assert "reboot first" in sim.set_torque(True, ["leg_1"]).refused["leg_1"]
    assert "leg_1" in sim.write_goals({"leg_1": 2.0}).skipped
    pos = s.position
    sim.step(1.0)
    # coasts to rest from its rate (rate x tau further), does not drive on to its goal
    assert sim.read_all()["leg_1"].position == pytest.approx(pos + s.velocity * TAU)
    assert sim.reboot(["leg_1"]).done == ("leg_1",)
    s = sim.read_all()["leg_1"]
    assert s.fault == ServoFault.OK and s.hardware_error == HardwareError.NONE and not s.torque and s.current == 0
    assert sim.set_torque(True, ["leg_1"]).done == ("leg_1",)
    assert sim.health().status == BusStatus.OK


def test_voltage_fault_torqued_off_by_the_bus(sim: SimServoBus, desc) -> None:  # noqa: ANN001
    sim.inject("pan", "voltage")
    assert sim.servos["pan"].torque  # not a self-shutdown error on the XM430
    s = sim.read_all()["pan"]
    assert s.voltage == pytest.approx(desc.battery.nominal_v / 2) and not s.torque
    assert s.hardware_error == HardwareError.INPUT_VOLTAGE and s.fault == ServoFault.HARDWARE_ERROR
    sim.reboot(["pan"])
    assert sim.read_all()["pan"].voltage == desc.battery.nominal_v


def test_persistent_overheating_survives_reboot(sim: SimServoBus) -> None:
    sim.inject("tilt", SimFault.OVERHEATING, persistent=True)
    assert sim.read_all()["tilt"].temperature == OVERHEAT_TEMPERATURE_C
    sim.reboot(["tilt"])
    s = sim.read_all()["tilt"]
    assert s.fault == ServoFault.HARDWARE_ERROR and s.temperature == OVERHEAT_TEMPERATURE_C
    sim.inject("leg_2", SimFault.OVERHEATING)
    sim.read_all()
    sim.reboot(["leg_2"])
    assert sim.read_all()["leg_2"].temperature == AMBIENT_TEMPERATURE_C


def test_no_reply(sim: SimServoBus) -> None:
    sim.write_goals({"wheel_2": 2.0})
    sim.step(0.1)
    before = sim.read_all()["wheel_2"]
    sim.inject("wheel_2", SimFault.NO_REPLY)
    sim.step(0.1)
    s = sim.read_all()["wheel_2"]
    assert s.fault == ServoFault.NO_REPLY and not s.fresh and s.velocity == before.velocity
    assert sim.health().faults == ["wheel_2: servo 'wheel_2' (id 2): no reply"]
    assert sim.write_goals({"wheel_2": 0.0}).skipped == {"wheel_2": "no reply"}
    assert sim.set_torque(False, ["wheel_2"]).refused == {"wheel_2": "no reply"}
    sim.clear("wheel_2")
    s = sim.read_all()["wheel_2"]
    assert s.fault == ServoFault.OK and s.fresh and s.velocity == pytest.approx(2.0 * (1 - math.exp(-4)))


def test_lost_bus_safe_state_and_reconnect(sim: SimServoBus) -> None:
    sim.write_goals({"wheel_1": 4.0, "leg_1": 2.0})
    sim.step(0.5)
    sim.disconnect("USB adapter unplugged")
    h = sim.health()
    assert h.status == BusStatus.LOST and h.faults[0] == "bus: USB adapter unplugged"
    r = sim.write_goals({"wheel_1": 4.0})
    assert r.status == BusStatus.LOST and r.sent == {} and r.skipped == {"wheel_1": "bus lost"}
    assert all(s.fault == ServoFault.BUS_LOST and not s.fresh for s in sim.read_all().values())
    leg = sim.servos["leg_1"].position
    sim.step(20 * TAU)
    assert sim.servos["wheel_1"].velocity == pytest.approx(0.0, abs=1e-6)  # wheels stopped
    assert sim.servos["leg_1"].position == pytest.approx(leg, abs=0.02)  # legs hold
    sim.reconnect()
    assert sim.health().status == BusStatus.OK
    assert sim.read_all()["wheel_1"].fresh


def test_sim_bus_has_no_events(desc) -> None:  # noqa: ANN001
    assert SimServoBus(desc).take_events() == []  # the interface's default: nothing to report
