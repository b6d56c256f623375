"""The real driver (DynamixelBus on dynamixel-sdk) against the emulator over a pty."""

from __future__ import annotations

import logging
import math
import termios
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from waiting import until

from robot_agent.servos import (
    BusStatus,
    BusUrlError,
    GoalError,
    HardwareError,
    ServoFault,
    ServoTimeoutError,
    open_bus,
)
from robot_agent.servos.dynamixel import BusEmulator, DynamixelBus
from robot_agent.servos.dynamixel.driver import FAST_BLOCK, FAST_READ_GIVE_UP, SLOW_READ_HZ, STATE_BLOCK
from robot_agent.servos.dynamixel.protocol import (
    BITS_PER_BYTE,
    sync_read_instruction_size,
    sync_read_reply_size,
    sync_write_size,
    wire_time_s,
)
from robot_agent.servos.dynamixel.servo_model import AMBIENT_TEMPERATURE_C, OVERHEAT_TEMPERATURE_C

RECONNECT_S = 0.05
UNIT = 0.229 * 2 * math.pi / 60  # rad/s per velocity unit
TICK = 2 * math.pi / 4096  # rad per tick


@pytest.fixture
def link(tmp_path: Path) -> Path:
    return tmp_path / "servos"


@pytest.fixture
def emu(desc, link: Path) -> Iterator[BusEmulator]:  # noqa: ANN001
    e = BusEmulator(desc, link=link).start()
    yield e
    e.stop()


@pytest.fixture
def bus(desc, emu: BusEmulator, link: Path) -> Iterator[DynamixelBus]:  # noqa: ANN001
    b = DynamixelBus(desc, str(link), reconnect_interval_s=RECONNECT_S)
    yield b
    b.close()


def test_connect_configures_modes_and_velocity_limits(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    assert bus.health().status == BusStatus.OK
    for j in desc.servos.joints:
        assert emu.get(j.id, "operating_mode") == j.mode
    w = desc.wheel_rate_limit
    assert [emu.get(i, "velocity_limit") for i in (1, 2, 3, 4)] == [math.ceil(w / 3 / UNIT)] * 4 == [177] * 4
    assert emu.get(5, "velocity_limit") == math.ceil(desc.limits.leg_rate * 3 / UNIT) == 188
    assert emu.get(7, "velocity_limit") == math.ceil(math.radians(desc.limits.pan_tilt_rate_deg) / UNIT) == 44
    assert bus.url == "dynamixel:" + str(emu.link) + "?baud=1000000"


def test_connect_sets_the_return_delay_time_from_the_description(desc, link: Path) -> None:  # noqa: ANN001
    """Servos fresh from the factory wait 500 us (250 units) before each status packet; the driver
    writes the description's delay (EEPROM: with torque off) and the servos answer at once."""
    factory = 250
    with BusEmulator(desc, link=link, return_delay_time=factory) as emu:
        assert all(emu.get(j.id, "return_delay_time") == factory for j in desc.servos.joints)
        bus = DynamixelBus(desc, str(link), reconnect_interval_s=RECONNECT_S)
        try:
            assert bus.health().status == BusStatus.OK
            want = round(desc.servos.return_delay_us / 2)
            assert [emu.get(j.id, "return_delay_time") for j in desc.servos.joints] == [want] * len(desc.servos.joints)
            assert want == 0
        finally:
            bus.close()


def test_goals_arrive_with_units_and_gearing(bus: DynamixelBus, emu: BusEmulator) -> None:
    res = bus.write_goals({"wheel_1": 3.0, "wheel_2": -3.0, "leg_1": 1.0, "leg_2": -1.0, "pan": 0.5, "tilt": -0.25})
    assert res.clamped == () and res.skipped == {} and res.status == BusStatus.OK
    bus.read_all()  # a request/response after the sync writes: the emulator has handled them
    # wheel = 3 x servo: 3 rad/s at the wheel is 1 rad/s at the servo
    assert emu.get(1, "goal_velocity") == round(1.0 / UNIT) == 42
    assert emu.get(2, "goal_velocity") == -42
    # leg = servo / 3: 1 rad at the joint is 3 rad at the servo (extended position, zero at 0)
    assert emu.get(5, "goal_position") == round(3.0 / TICK) == 1956
    assert emu.get(6, "goal_position") == -1956
    # pan/tilt: 1:1, position mode, joint zero at the centre tick 2048
    assert emu.get(7, "goal_position") == 2048 + round(0.5 / TICK) == 2374
    assert emu.get(8, "goal_position") == 2048 - round(0.25 / TICK) == 1885


def test_homing_offsets_shift_position_goals_and_readings(desc, emu: BusEmulator, link: Path) -> None:  # noqa: ANN001
    with DynamixelBus(desc, str(link), homing={"leg_1": 100, "pan": -48}) as b:
        b.write_goals({"leg_1": 1.0, "pan": 0.0})
        emu.set_shaft(6, 500)
        states = b.read_all()
        assert emu.get(5, "goal_position") == 1956 + 100
        assert emu.get(7, "goal_position") == 2048 - 48
        # torque off, shaft where it was: leg_1 reads (0 - 100) ticks at the servo, / 3 at the joint
        assert states["leg_1"].position == pytest.approx(-100 * TICK / 3)
        assert states["leg_2"].position == pytest.approx(500 * TICK / 3)
        # pan rests at the turn's centre (tick 2048); with homing -48 that reads +48 ticks
        assert states["pan"].position == pytest.approx((2048 - (2048 - 48)) * TICK)
    with pytest.raises(ValueError, match="unknown joints"):
        DynamixelBus(desc, str(link), homing={"arm_lift": 1}, connect=False)


def test_present_states_come_back_converted(bus: DynamixelBus, emu: BusEmulator) -> None:
    emu.set_load_current(1, 100)
    emu.set_shaft(5, 3000)
    assert bus.set_torque(True, ["wheel_1"]).done == ("wheel_1",)
    bus.write_goals({"wheel_1": 3.0})
    # wait through the driver, whose reads keep the bus watchdog fed; current comes at the slow rate
    assert until(lambda: bus.read_all()["wheel_1"].velocity == pytest.approx(42 * UNIT * 3))
    assert until(lambda: bus.read_all()["wheel_1"].current == pytest.approx(100 * 2.69e-3))
    before = emu.get(1, "present_position")  # the wheel turns on while we read: bracket it
    s = bus.read_all()
    after = emu.get(1, "present_position")
    w = s["wheel_1"]
    assert w.fresh and w.fault == ServoFault.OK and w.torque
    assert w.velocity == pytest.approx(42 * UNIT * 3)  # 3.0216 rad/s at the wheel
    assert w.current == pytest.approx(100 * 2.69e-3)  # 0.269 A
    assert w.voltage == pytest.approx(bus.desc.battery.nominal_v)
    assert w.temperature == 30.0
    assert (before - 2) * TICK * 3 <= w.position <= (after + 2) * TICK * 3
    assert s["leg_1"].position == pytest.approx(3000 * TICK / 3)  # 0.767 rad
    assert s["leg_1"].current == 0.0 and not s["leg_1"].torque


def test_legs_move_at_their_rate_limit(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    assert bus.set_torque(True, ["leg_1"]).done == ("leg_1",)
    bus.write_goals({"leg_1": 2.0})
    t0 = time.monotonic()
    time.sleep(0.6 * desc.control.watchdog_s)  # a silence shorter than the servos' bus watchdog
    s = bus.read_all()["leg_1"]
    dt = s.stamp - t0
    # the Velocity Limit the driver set (188 units) is the joint's 1.5 rad/s, and a bit
    assert 0 < s.position <= 188 * UNIT / 3 * dt + 3 * TICK
    assert s.position >= 0.8 * desc.limits.leg_rate * (dt - 0.05)
    assert s.velocity == pytest.approx(188 * UNIT / 3, rel=0.05)


def test_out_of_range_goals_are_clamped_and_reported(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    w = desc.wheel_rate_limit
    res = bus.write_goals({"wheel_1": 20.0, "wheel_2": -20.0, "leg_1": 5.0, "leg_2": 1.0, "pan": math.pi, "tilt": 2.0})
    by = {c.joint: c for c in res.clamped}
    assert set(by) == {"wheel_1", "wheel_2", "leg_1", "leg_2", "pan", "tilt"}
    assert by["wheel_1"].applied == pytest.approx(w) and by["wheel_2"].applied == pytest.approx(-w)
    assert (by["leg_1"].applied, by["leg_2"].applied) == (3.2, 0.1)
    assert by["tilt"].applied == pytest.approx(math.pi / 2)
    # pan +180 deg is tick 4096, one past the position-mode range: clamped to 4095 as well
    assert by["pan"].applied == pytest.approx(2047 * TICK)
    assert any(r.startswith("wheel_1 goal 20 rad/s clamped to 12.68 rad/s") for r in res.reports)
    bus.read_all()
    assert emu.get(1, "goal_velocity") == round(w / 3 / UNIT) == 176
    assert emu.get(2, "goal_velocity") == -176
    assert emu.get(5, "goal_position") == round(3.2 * 3 / TICK) == 6258
    assert emu.get(6, "goal_position") == round(0.1 * 3 / TICK) == 196
    assert emu.get(7, "goal_position") == 4095
    assert emu.get(8, "goal_position") == 2048 + 1024


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_and_inf_goals_are_refused_and_nothing_is_sent(bus: DynamixelBus, emu: BusEmulator, bad: float) -> None:
    bus.write_goals({"wheel_1": 1.5})
    bus.read_all()
    packets = emu.stats.packets
    with pytest.raises(GoalError) as info:
        bus.write_goals({"wheel_1": 3.0, "leg_2": bad})
    msg = str(info.value)
    assert "leg_2" in msg and "\n" not in msg and "nothing sent" in msg
    assert isinstance(info.value, ValueError)
    assert emu.stats.packets == packets
    assert emu.get(1, "goal_velocity") == round(0.5 / UNIT) == 21
    with pytest.raises(GoalError, match="unknown servo joint 'arm_lift'"):
        bus.write_goals({"arm_lift": 0.1})


def test_overload_torques_off_until_reboot(bus: DynamixelBus, emu: BusEmulator) -> None:
    r = bus.set_torque(True)
    assert r.done == bus.joints, r.refused
    assert emu.get(5, "torque_enable") == 1
    emu.inject_fault(5, HardwareError.OVERLOAD)
    states = bus.read_all()
    leg = states["leg_1"]
    assert leg.fault == ServoFault.HARDWARE_ERROR and leg.hardware_error == HardwareError.OVERLOAD and not leg.torque
    assert leg.fresh  # still read: its state is still worth knowing
    h = bus.health()
    assert h.status == BusStatus.DEGRADED
    assert h.faults == ["leg_1: servo 'leg_1' (id 5): hardware error (overload); torque off until reboot"]
    assert emu.get(5, "torque_enable") == 0
    # refused torque, goals skipped, the others unaffected
    r = bus.set_torque(True, ["leg_1", "leg_2"])
    assert r.done == ("leg_2",) and "reboot first" in r.refused["leg_1"]
    w = bus.write_goals({"leg_1": 1.0, "leg_2": -1.0})
    assert "leg_1" in w.skipped and w.sent == {"leg_2": -1.0}
    bus.read_all()
    assert emu.get(5, "torque_enable") == 0 and emu.get(5, "goal_position") != 1956
    assert emu.get(6, "goal_position") == -1956
    # only an explicit reboot brings it back (torque off after it)
    rb = bus.reboot(["leg_1"])
    assert rb.done == ("leg_1",) and rb.refused == {}
    assert emu.get(5, "hardware_error_status") == 0
    s = bus.read_all()["leg_1"]
    assert s.fault == ServoFault.OK and s.hardware_error == HardwareError.NONE and not s.torque
    assert bus.health().status == BusStatus.OK
    r = bus.set_torque(True, ["leg_1"])
    assert r.done == ("leg_1",), r.refused
    assert emu.get(5, "torque_enable") == 1


def test_voltage_error_is_torqued_off_by_the_driver(bus: DynamixelBus, emu: BusEmulator) -> None:
    bus.set_torque(True, ["pan"])
    emu.inject_fault(7, HardwareError.INPUT_VOLTAGE)  # not in the servo's Shutdown mask
    assert emu.get(7, "torque_enable") == 1
    s = bus.read_all()["pan"]
    assert s.fault == ServoFault.HARDWARE_ERROR and s.hardware_error == HardwareError.INPUT_VOLTAGE
    assert s.voltage == pytest.approx(9.4)
    assert emu.get(7, "torque_enable") == 0  # the driver did it


def test_persistent_overheating_comes_back_after_reboot(bus: DynamixelBus, emu: BusEmulator) -> None:
    emu.inject_fault(8, HardwareError.OVERHEATING, persistent=True)
    assert bus.read_all()["tilt"].temperature == 85.0
    r = bus.reboot(["tilt"])
    assert r.done == () and "overheating" in r.refused["tilt"]
    assert bus.read_all()["tilt"].fault == ServoFault.HARDWARE_ERROR


def test_crc_corrupted_reply_is_retried(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    emu.set_shaft(3, 1234)
    before = dict(bus.health().counters)
    emu.corrupt_replies(1, ids=[3])
    states = bus.read_all()
    after = bus.health().counters
    assert all(s.fresh and s.fault == ServoFault.OK for s in states.values())
    assert states["wheel_3"].position == pytest.approx(1234 * TICK * 3)
    assert after["crc_errors"] - before["crc_errors"] == 1
    assert after["retries"] - before["retries"] == 1
    assert emu.stats.corrupted == 1
    # more corrupt replies than retries: that servo is reported, the rest still read
    emu.corrupt_replies(desc.servos.max_retries + 1, ids=[3])
    states = bus.read_all()
    assert states["wheel_3"].fault == ServoFault.NO_REPLY and not states["wheel_3"].fresh
    assert "servo 'wheel_3' (id 3) did not answer the state read within 20 ms (4 attempts)" in bus.health().faults[0]
    assert all(s.fresh for n, s in states.items() if n != "wheel_3")
    # it is probed again and comes back by itself
    assert until(lambda: bus.read_all()["wheel_3"].fault == ServoFault.OK, timeout=1.0)


def test_missing_id_times_out_with_a_clear_error(desc, link: Path) -> None:  # noqa: ANN001
    with BusEmulator(desc, ids=range(1, 8), link=link):
        expected = r"servo 'tilt' \(id 8\) did not answer .* within 20 ms \(4 attempts\)"
        with pytest.raises(ServoTimeoutError, match=expected):
            DynamixelBus(desc, str(link), strict=True)
        with DynamixelBus(desc, str(link), reconnect_interval_s=10.0) as b:
            h = b.health()
            assert h.status == BusStatus.DEGRADED and h.servos["tilt"].fault == ServoFault.NO_REPLY
            assert [n for n, s in h.servos.items() if s.fault != ServoFault.OK] == ["tilt"]
            t0 = time.perf_counter()
            with pytest.raises(ServoTimeoutError) as info:
                b.ping("tilt")
            elapsed = time.perf_counter() - t0
            assert "servo 'tilt' (id 8) did not answer ping within 20 ms (4 attempts" in str(info.value)
            assert 4 * 0.020 <= elapsed < 0.5
            assert b.ping("pan") == 1020
            # the cycle leaves it out, so one missing servo does not cost a timeout every cycle
            t0 = time.perf_counter()
            states = b.read_all()
            assert time.perf_counter() - t0 < 0.015
            assert states["tilt"].fault == ServoFault.NO_REPLY and states["pan"].fresh


def test_servo_going_silent_and_coming_back(bus: DynamixelBus, emu: BusEmulator) -> None:
    emu.set_silent(4)
    s = bus.read_all()
    assert s["wheel_4"].fault == ServoFault.NO_REPLY and not s["wheel_4"].fresh
    assert bus.health().status == BusStatus.DEGRADED
    assert "wheel_4" in bus.write_goals({"wheel_4": 1.0}).skipped
    emu.set_silent(4, False)
    assert until(lambda: bus.read_all()["wheel_4"].fault == ServoFault.OK, timeout=1.0)
    assert bus.health().status == BusStatus.OK


def test_lost_bus_safe_state_and_reconnect(desc, emu: BusEmulator, bus: DynamixelBus, link: Path) -> None:  # noqa: ANN001
    bus.set_torque(True)
    bus.write_goals({"wheel_1": 3.0, "wheel_2": 3.0, "leg_1": 0.5})
    bus.read_all()
    assert emu.get(1, "goal_velocity") == 42
    # every servo goes quiet, the port stays: no replies -> LOST, and the wheel stop reaches them
    for i in range(1, 9):
        emu.set_silent(i)
    states = bus.read_all()
    assert all(s.fault == ServoFault.BUS_LOST and not s.fresh for s in states.values())
    h = bus.health()
    assert h.status == BusStatus.LOST and "no servo answered" in h.message and "wheel stop attempted" in h.message
    assert until(lambda: emu.get(1, "goal_velocity") == 0 and emu.get(2, "goal_velocity") == 0)
    assert emu.get(5, "goal_position") == round(0.5 * 3 / TICK) == 978  # legs hold their last goal
    for i in range(1, 9):
        emu.set_silent(i, False)
    assert until(lambda: bus.read_all()["wheel_1"].fresh, timeout=1.0)
    assert bus.health().status == BusStatus.OK and bus.health().counters["reconnects"] == 1
    assert [emu.get(i, "bus_watchdog") for i in range(1, 9)] == [15] * 8
    # now the port itself disappears
    emu.stop()
    assert not link.exists()
    states = bus.read_all()
    assert all(s.fault == ServoFault.BUS_LOST for s in states.values())
    assert states["wheel_1"].position == pytest.approx(bus.read_all()["wheel_1"].position)  # last known value
    assert bus.health().status == BusStatus.LOST
    w = bus.write_goals({"wheel_1": 1.0, "leg_1": 9.0})  # never raises; clamps still reported
    assert w.status == BusStatus.LOST and w.sent == {} and [c.joint for c in w.clamped] == ["leg_1"]
    assert bus.set_torque(False).refused["wheel_1"] == "bus lost"
    time.sleep(2 * RECONNECT_S)
    assert bus.read_all()["wheel_1"].fault == ServoFault.BUS_LOST
    assert "cannot open" in bus.health().message
    # a new emulator at the same path: the driver reconnects and configures it
    with BusEmulator(desc, link=link) as emu2:
        assert until(lambda: bus.read_all()["wheel_1"].fresh, timeout=1.0)
        h = bus.health()
        assert h.status == BusStatus.OK and h.counters["reconnects"] == 2 and h.counters["losses"] == 2
        assert emu2.get(5, "operating_mode") == 4 and emu2.get(1, "velocity_limit") == 177
        assert [emu2.get(i, "bus_watchdog") for i in range(1, 9)] == [15] * 8  # re-armed on reconnect
        assert emu2.get(1, "goal_velocity") == 0  # wheels zeroed on reconnect
        assert not bus.read_all()["wheel_1"].torque  # a fresh servo: torque as it reports it (off)
        bus.write_goals({"wheel_1": 3.0})
        bus.read_all()
        assert emu2.get(1, "goal_velocity") == 42


def test_absent_port_at_start_then_appears(desc, link: Path) -> None:  # noqa: ANN001
    with DynamixelBus(desc, str(link), reconnect_interval_s=RECONNECT_S) as b:
        h = b.health()
        assert h.status == BusStatus.LOST and f"cannot open {link}" in h.message
        assert all(s.fault == ServoFault.BUS_LOST for s in h.servos.values())
        assert all(math.isnan(s.position) and not s.fresh for s in b.read_all().values())
        with BusEmulator(desc, link=link):
            assert until(lambda: b.read_all()["pan"].fresh, timeout=1.0)
            assert b.health().status == BusStatus.OK


def test_open_bus_urls(desc, emu: BusEmulator, link: Path) -> None:  # noqa: ANN001
    with open_bus(f"dynamixel:{link}?baud=1000000", desc) as b:
        assert isinstance(b, DynamixelBus) and b.baud == 1_000_000 and b.health().status == BusStatus.OK
    with pytest.raises(BusUrlError) as info:
        open_bus(f"dynamixel:{link}?baud=1234", desc)
    assert str(info.value) == (
        "baud 1234 is not a rate the XM430-W350-T can do "
        "(9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)"
    )
    with open_bus(f"dynamixel:{link}?baud=57600", desc, reconnect_interval_s=10.0) as b:
        h = b.health()
        assert h.status == BusStatus.LOST and "at 57600 baud" in h.message


def test_values_needing_byte_stuffing_are_never_sent_raw(bus: DynamixelBus, emu: BusEmulator) -> None:
    """dynamixel-sdk 4.1 sends instructions unstuffed; a goal encoding as FF FF FD would put a
    header on the bus. Clamped goals never do; a hold goal from a strange position is refused."""
    emu.set_shaft(5, -131073)  # present position FF FF FD FF
    r = bus.set_torque(True, ["leg_1"])
    assert r.done == () and "byte stuffing" in r.refused["leg_1"]
    assert emu.get(5, "torque_enable") == 0
    assert bus.read_all()["leg_1"].position == pytest.approx(-131073 * TICK / 3)


# -- the servos' own Bus Watchdog --------------------------------------------------------------

EXPIRED = -1  # what Bus Watchdog reads once it has expired


def armed_units(desc) -> int:  # noqa: ANN001
    return round(desc.control.watchdog_s / 0.020)  # the XM430's 20 ms unit


def drive(bus: DynamixelBus, goals: dict[str, float], emu: BusEmulator) -> None:
    """Cycle (read all, write goals) until wheel_1 runs at its goal, as a control loop would."""
    assert until(lambda: bus.read_all() is not None and bus.write_goals(goals).sent == goals
                 and emu.get(1, "present_velocity") == 42)


def test_watchdog_armed_at_connect_and_after_reboot(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    assert armed_units(desc) == 15
    assert [emu.get(j.id, "bus_watchdog") for j in desc.servos.joints] == [15] * 8
    assert bus.reboot(["wheel_2", "pan"]).done == ("wheel_2", "pan")
    assert emu.get(2, "bus_watchdog") == 15 and emu.get(7, "bus_watchdog") == 15  # a reboot left it at 0
    assert bus.health().counters["watchdog_trips"] == 0 and bus.take_events() == []


def test_expired_watchdog_left_by_a_dead_controller_is_cleared_at_connect(desc, emu: BusEmulator, link: Path) -> None:  # noqa: ANN001
    # a controller drives, then dies: nothing more on the bus, and the servos stop by themselves
    with DynamixelBus(desc, str(link)) as first:
        assert first.set_torque(True).done == first.joints
        drive(first, {"wheel_1": 3.0}, emu)
    assert until(lambda: len(emu.trips) == 8)
    assert emu.get(1, "bus_watchdog") == EXPIRED and emu.get(1, "goal_velocity") == 0
    # the next controller clears the error at connect (torque is still on) and drives again
    with DynamixelBus(desc, str(link), reconnect_interval_s=RECONNECT_S) as b:
        assert [emu.get(j.id, "bus_watchdog") for j in desc.servos.joints] == [15] * 8
        assert b.read_all()["wheel_1"].torque
        res = b.write_goals({"wheel_1": 3.0, "pan": 0.5})
        assert res.skipped == {} and set(res.sent) == {"wheel_1", "pan"}
        b.read_all()
        assert emu.get(1, "goal_velocity") == 42 and emu.get(7, "goal_position") == 2048 + round(0.5 / TICK)
        assert b.health().counters["watchdog_trips"] == 0 and b.take_events() == []


def test_a_stalled_driver_trips_the_servos_and_recovers(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    wheels = {f"wheel_{i}": 3.0 for i in (1, 2, 3, 4)}
    assert bus.set_torque(True).done == bus.joints
    drive(bus, wheels, emu)
    stall_s = 2 * desc.control.watchdog_s
    time.sleep(stall_s)  # the process stalls: no packet at all for 0.6 s
    # the servos stopped by themselves (seen through the emulator's test API: no packet)
    assert until(lambda: len(emu.trips) == 8)
    assert [emu.get(i, "bus_watchdog") for i in range(1, 9)] == [EXPIRED] * 8
    assert [emu.get(i, "goal_velocity") for i in (1, 2, 3, 4)] == [0] * 4
    # the next cycle sees its own silence, finds them expired, clears, holds and re-arms them
    bus.read_all()
    assert bus.health().counters["watchdog_trips"] == 8
    (event,) = bus.take_events()
    assert event.startswith("servo bus watchdog expired on wheel_1 (id 1), wheel_2 (id 2), ")
    assert "tilt (id 8): stopped by itself after 300 ms without an instruction packet" in event and "\n" not in event
    silence_ms = float(event.split("longest silence: ")[1].split(" ms")[0])
    assert silence_ms >= stall_s * 1000
    assert bus.take_events() == []
    assert [emu.get(i, "bus_watchdog") for i in range(1, 9)] == [15] * 8
    assert [emu.get(i, "goal_velocity") for i in (1, 2, 3, 4)] == [0] * 4
    assert emu.get(5, "goal_position") == emu.get(5, "present_position")
    # goals take effect again
    drive(bus, wheels, emu)
    assert bus.health().status == BusStatus.OK and bus.health().counters["watchdog_trips"] == 8
    # a stall right before a write: that write finds it, holds the servos, says so; the next moves them
    time.sleep(stall_s)
    res = bus.write_goals(wheels)
    assert res.sent == {} and set(res.skipped) == set(wheels)
    assert "bus watchdog had expired: cleared and re-armed, holding" in res.skipped["wheel_1"]
    bus.read_all()
    assert emu.get(1, "goal_velocity") == 0 and bus.health().counters["watchdog_trips"] == 16
    assert len(bus.take_events()) == 1
    assert bus.write_goals(wheels).sent == wheels
    bus.read_all()
    assert emu.get(1, "goal_velocity") == 42


def test_backstop_check_finds_an_expiry_the_driver_did_not_cause(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    """A servo can expire while the driver keeps talking (e.g. it missed packets): the ~1 Hz check finds it."""
    assert bus.set_torque(True, ["wheel_3"]).done == ("wheel_3",)
    emu.set(3, "bus_watchdog", EXPIRED)
    t0 = time.monotonic()
    assert until(lambda: bus.read_all() is not None and bus.health().counters["watchdog_trips"] == 1, timeout=3.0)
    assert time.monotonic() - t0 < 1.0 + 0.5  # the check interval, and a margin
    (event,) = bus.take_events()
    assert "wheel_3 (id 3)" in event and "wheel_1" not in event
    silence_s = float(event.split("longest silence: ")[1].split(" ms")[0]) / 1000
    assert silence_s < desc.control.watchdog_s  # not a silence of ours that could have tripped it
    assert emu.get(3, "bus_watchdog") == 15


# -- the cycle of issue 14: Fast Sync Read, slow-rate fields, higher bauds -----------------------


def state_key(s) -> tuple:  # noqa: ANN001
    return (s.position, s.velocity, s.current, s.voltage, s.temperature, s.hardware_error, s.torque, s.fault, s.fresh)


def test_fast_sync_read_gives_the_states_plain_sync_read_gives(desc, emu: BusEmulator, link: Path) -> None:  # noqa: ANN001
    ids = [j.id for j in desc.servos.joints]
    for i in ids:  # torque off: nothing moves, so two buses in turn see the same servos
        emu.set_shaft(i, 100 * i)
        emu.servo(i).temperature = 30.0 + i
        emu.servo(i).voltage = 110 + i
    with DynamixelBus(desc, str(link)) as fast:
        assert fast.read_method == "fast sync read" and fast.health().counters["fast_sync_read"] == 1
        block = fast.table.span(*STATE_BLOCK)
        assert fast.io.fast_sync_read(block, ids) == fast.io.sync_read(block, ids)  # byte for byte, error bytes too
        by_fast = fast.read_all()
    for i in ids:
        emu.set_fast_sync_read(i, False)
    with DynamixelBus(desc, str(link)) as plain:
        firmware = plain.table["firmware_version"].initial
        assert plain.read_method.startswith(
            f"sync read (no answer to Fast Sync Read from servo 'wheel_1' (id 1), firmware {firmware}, "
        )
        assert plain.health().counters["fast_sync_read"] == 0
        by_plain = plain.read_all()
    assert {n: state_key(s) for n, s in by_fast.items()} == {n: state_key(s) for n, s in by_plain.items()}
    leg = by_fast["leg_1"]
    assert leg.fresh and leg.position == pytest.approx(500 * TICK / 3)
    assert (leg.temperature, leg.voltage, leg.current) == (35.0, pytest.approx(11.5), 0.0)


def test_fallback_to_sync_read_when_a_servo_lacks_fast_sync_read(desc, emu: BusEmulator, link: Path, caplog) -> None:  # noqa: ANN001
    emu.set_fast_sync_read(7, False)
    with caplog.at_level(logging.INFO, logger="robot_agent.servos.dynamixel.driver"):
        b = DynamixelBus(desc, str(link))
    with b:
        firmware = b.table["firmware_version"].initial
        why = f"no answer to Fast Sync Read from servo 'pan' (id 7), firmware {firmware}"
        assert b.read_method == f"sync read ({why})"
        assert [r.getMessage() for r in caplog.records] == [f"servo bus {b.url}: reading with plain Sync Read: {why}"]
        assert b.health().status == BusStatus.OK and b.health().counters["fast_sync_read"] == 0
        tried = emu.stats.by_instruction["FAST_SYNC_READ"]
        assert tried == 1 + len(desc.servos.joints)  # all at once, then each to name the one
        for _ in range(2 * b.slow_every):
            assert all(s.fresh and s.fault == ServoFault.OK for s in b.read_all().values())
        assert emu.stats.by_instruction["FAST_SYNC_READ"] == tried  # the cycle never asks again


def test_fast_sync_read_given_up_when_a_servo_stops_answering_it(bus: DynamixelBus, emu: BusEmulator) -> None:
    assert bus.fast_sync_read
    bus.read_all()
    emu.set_fast_sync_read(3, False)  # e.g. a servo swapped for one with older firmware
    # each fast read misses it; the plain sync read after it still gets every servo
    assert until(lambda: all(s.fresh for s in bus.read_all().values()) and not bus.fast_sync_read)
    assert bus.health().counters["fast_read_fallbacks"] == FAST_READ_GIVE_UP == 3
    firmware = bus.table["firmware_version"].initial
    assert bus.read_method == (
        "sync read (Fast Sync Read failed 3 times in a row while Sync Read answered; "
        f"no answer to it from servo 'wheel_3' (id 3), firmware {firmware})"
    )
    tried = emu.stats.by_instruction["FAST_SYNC_READ"]
    assert all(s.fresh for s in bus.read_all().values())
    assert emu.stats.by_instruction["FAST_SYNC_READ"] == tried


def test_slow_fields_arrive_at_the_slow_rate_and_motion_every_cycle(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    assert bus.slow_every == round(desc.control.rate_hz / SLOW_READ_HZ) == 20
    assert bus.read_all()["wheel_2"].temperature == AMBIENT_TEMPERATURE_C  # the first cycle reads the whole block
    emu.servo(2).temperature = 47.0
    emu.servo(2).voltage = 117
    for k in range(1, bus.slow_every):
        emu.set_shaft(2, 10 * k)
        s = bus.read_all()["wheel_2"]
        assert s.fresh and s.position == pytest.approx(10 * k * TICK * 3)  # wheel = 3 x servo
        assert s.temperature == AMBIENT_TEMPERATURE_C  # as of the last whole-block read
    s = bus.read_all()["wheel_2"]
    assert (s.temperature, s.voltage) == (47.0, pytest.approx(11.7))


def test_hardware_error_noticed_in_the_cycle_it_appears(bus: DynamixelBus, emu: BusEmulator) -> None:
    assert bus.set_torque(True).done == bus.joints
    bus.read_all()
    bus.read_all()  # past the whole-block cycle: the next one reads velocity and position only
    emu.inject_fault(8, HardwareError.OVERHEATING)
    s = bus.read_all()["tilt"]
    # the Alert bit of its part of the Fast Sync Read: Hardware Error Status, then its whole block, read at once
    assert s.fault == ServoFault.HARDWARE_ERROR and s.hardware_error == HardwareError.OVERHEATING and not s.torque
    assert s.temperature == OVERHEAT_TEMPERATURE_C
    assert emu.get(8, "torque_enable") == 0
    assert bus.health().faults == ["tilt: servo 'tilt' (id 8): hardware error (overheating); torque off until reboot"]


def test_cycle_bytes_fit_30_percent_of_the_period_at_1_mbps(bus: DynamixelBus, emu: BusEmulator, desc) -> None:  # noqa: ANN001
    """Counted bytes (not timing): every cycle of read all + write all at most 30% of the control
    period on a 1 Mbps 8N1 wire; the cycle before issue 14 (plain sync read of the whole block) was not."""
    period_s, baud = 1.0 / desc.control.rate_hz, desc.servos.baud
    budget = 0.3 * period_s * baud / BITS_PER_BYTE  # bytes
    n = len(desc.servos.joints)
    wheels = sum(1 for j in desc.servos.joints if j.mode == 1)
    goal = bus.table["goal_velocity"].size
    writes = sync_write_size(wheels, goal) + sync_write_size(n - wheels, goal)
    fast_len, whole_len = bus.table.span(*FAST_BLOCK)[1], bus.table.span(*STATE_BLOCK)[1]

    def read(length: int, fast: bool) -> int:
        return sync_read_instruction_size(n) + sync_read_reply_size(n, length, fast)

    motion, whole = read(fast_len, True) + writes, read(whole_len, True) + writes
    errors, old = motion + read(1, True), read(whole_len, False) + writes
    assert (motion, whole, errors, old, budget) == (194, 298, 264, 346, 300)
    assert bus.set_torque(True).done == bus.joints
    goals = {j: 0.0 for j in bus.joints}

    def wire_bytes() -> int:
        t = bus.io.totals()
        return t["tx_bytes"] + t["rx_bytes"]

    def trouble() -> int:
        c = bus.health().counters
        return c["retries"] + c["timeouts"] + c["crc_errors"]

    clean: dict[int, list[int]] = {}  # phase of the cycle among slow_every -> bytes of its clean cycles

    def collected() -> bool:
        """One cycle; its bytes kept unless it had to retry (a late answer on a loaded machine costs more)."""
        phase, before, errs = bus.reads.phase, wire_bytes(), trouble()
        assert all(s.fresh for s in bus.read_all().values())
        assert bus.write_goals(goals).sent == goals
        if trouble() == errs:
            clean.setdefault(phase, []).append(wire_bytes() - before)
        return len(clean) == bus.slow_every and sum(map(len, clean.values())) >= 2 * bus.slow_every

    assert until(collected, timeout=30.0)
    counts = [n for ns in clean.values() for n in ns]
    assert max(counts) <= budget and wire_time_s(max(counts), baud) <= 0.3 * period_s
    assert set(clean[0]) == {whole}  # current, voltage, temperature at 5 Hz
    assert set(clean[bus.slow_every // 2]) == {errors}  # Hardware Error Status, between them
    assert set(counts) <= {motion, whole, errors}  # (a 1 Hz watchdog check, if one falls here, is a one-byte read)
    assert sum(counts) / len(counts) <= 0.21 * period_s * baud / BITS_PER_BYTE
    assert old > budget


@pytest.mark.parametrize("bad", [1234, 250_000, 921_600])  # 921600: the SDK's, not the XM430's
def test_a_baud_the_servo_cannot_do_is_refused_in_one_line(desc, link: Path, bad: int) -> None:  # noqa: ANN001
    with pytest.raises(BusUrlError) as info:
        open_bus(f"dynamixel:{link}?baud={bad}", desc)
    rates = ", ".join(map(str, sorted(DynamixelBus(desc, str(link), connect=False).table.baud_codes)))
    assert str(info.value) == f"baud {bad} is not a rate the XM430-W350-T can do ({rates})"
    assert rates.endswith("4000000, 4500000") and "\n" not in str(info.value)
    with pytest.raises(BusUrlError, match="^bad servo bus 'dynamixel:/dev/x[?]baud=fast': baud must be a positive"):
        open_bus("dynamixel:/dev/x?baud=fast", desc)


@pytest.mark.parametrize("baud", [2_000_000, 3_000_000, 4_000_000, 4_500_000])
def test_the_driver_runs_at_higher_bauds(desc, link: Path, baud: int) -> None:  # noqa: ANN001
    with BusEmulator(desc, link=link, baud=baud) as e:
        with open_bus(f"dynamixel:{link}?baud={baud}", desc) as b:
            assert b.health().status == BusStatus.OK and b.fast_sync_read and b.url.endswith(f"?baud={baud}")
            assert e.get(1, "baud_rate") == b.table.baud_codes[baud]
            assert all(s.fresh for s in b.read_all().values())
        if not hasattr(termios, f"B{baud}"):
            return  # a rate pyserial sets through BOTHER: the emulator cannot tell it from another
        # servos at this rate, a driver at the description's 1 Mbps: nothing answers
        with DynamixelBus(desc, str(link), reconnect_interval_s=10.0) as slow:
            h = slow.health()
            assert h.status == BusStatus.LOST and f"at {desc.servos.baud} baud" in h.message
