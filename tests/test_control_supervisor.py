"""The static-only reconfiguration supervisor: every transition, every refusal and its reason."""

from __future__ import annotations

import math

import pytest

from robot_agent.control.supervisor import Mode, Supervisor
from robot_agent.description import load_description
from robot_agent.model.geometry import in_straight_line

DESC = load_description()
C = DESC.control
DWELL = C.stationary_dwell_s
WATCHDOG = C.watchdog_s
TOL = C.reconfig_tolerance
STILL = (0.0, 0.0, 0.0, 0.0)
LEGS = (0.5, -0.5)  # about (29, -29) deg: clear of the straight line
ARM = (0.2, 0.0, 0.0)
rad = math.radians


def idle_supervisor(t0: float = 0.0) -> tuple[Supervisor, float]:
    """A supervisor that has seen still wheels for the dwell time: IDLE at the returned time."""
    sup = Supervisor.from_description(DESC)
    sup.tick(t0, STILL, LEGS, ARM)
    t = t0 + DWELL
    assert sup.tick(t, STILL, LEGS, ARM).mode is Mode.IDLE
    return sup, t


def driving_supervisor() -> tuple[Supervisor, float]:
    sup, t = idle_supervisor()
    assert sup.command_twist(t, 0.2, 0.0, 0.0).accepted
    assert sup.tick(t, STILL, LEGS, ARM).mode is Mode.DRIVING
    return sup, t


def reconfiguring_supervisor(target=(0.9, -0.9)) -> tuple[Supervisor, float]:
    sup, t = idle_supervisor()
    assert sup.command_legs(t, *target).accepted
    assert sup.tick(t + 0.01, STILL, LEGS, ARM).mode is Mode.RECONFIGURING
    return sup, t + 0.01


# --- stationarity and dwell ----------------------------------------------------------------


def test_starts_settling_and_becomes_idle_after_the_dwell():
    sup = Supervisor.from_description(DESC)
    assert sup.mode is Mode.SETTLING
    out = sup.tick(10.0, STILL, LEGS, ARM)
    assert out.mode is Mode.SETTLING and not out.stationary
    assert out.leg_targets == LEGS  # the legs hold where they are found
    assert out.twist == (0.0, 0.0, 0.0) and not out.stop
    assert sup.tick(10.0 + DWELL - 0.01, STILL, LEGS, ARM).mode is Mode.SETTLING
    out = sup.tick(10.0 + DWELL, STILL, LEGS, ARM)
    assert out.mode is Mode.IDLE and out.stationary


def test_dwell_timing_for_a_leg_command():
    sup = Supervisor.from_description(DESC)
    sup.tick(0.0, STILL, LEGS, ARM)
    sup.tick(DWELL - 0.2, STILL, LEGS, ARM)
    d = sup.command_legs(DWELL - 0.2, 0.9, -0.9)
    assert not d.accepted
    assert d.reason.startswith("refused: ")
    assert f"still for only {DWELL - 0.2:.2f} s" in d.reason and f"needs {DWELL:.2f} s still" in d.reason
    assert sup.command_legs(DWELL, 0.9, -0.9).accepted


def test_wheels_moving_restart_the_dwell():
    sup = Supervisor.from_description(DESC)
    sup.tick(0.0, STILL, LEGS, ARM)
    sup.tick(0.4, (0.0, 0.8, 0.0, 0.0), LEGS, ARM)  # pushed: wheel 2 turns
    d = sup.command_legs(0.4, 0.9, -0.9)
    assert not d.accepted
    assert d.reason == "refused: base is moving (wheel 2 at 0.80 rad/s); stop before reconfiguring"
    sup.tick(0.5, STILL, LEGS, ARM)
    assert sup.tick(0.5 + DWELL - 0.01, STILL, LEGS, ARM).mode is Mode.SETTLING  # dwell from 0.5, not 0
    assert sup.tick(0.5 + DWELL, STILL, LEGS, ARM).mode is Mode.IDLE


def test_stationary_threshold_is_strict_and_sign_blind():
    sup = Supervisor.from_description(DESC)
    below, at = 0.99 * C.stationary_wheel_rate, C.stationary_wheel_rate
    sup.tick(0.0, (below, -below, below, -below), LEGS, ARM)
    assert sup.tick(DWELL, (below, -below, below, -below), LEGS, ARM).mode is Mode.IDLE
    assert sup.tick(DWELL + 0.01, (0.0, 0.0, -at, 0.0), LEGS, ARM).mode is Mode.SETTLING


def test_idle_to_settling_when_the_wheels_move():
    sup, t = idle_supervisor()
    assert sup.tick(t + 0.01, (0.3, 0.0, 0.0, 0.0), LEGS, ARM).mode is Mode.SETTLING


def test_non_finite_wheel_rates_are_never_still():
    sup = Supervisor.from_description(DESC)
    sup.tick(0.0, STILL, LEGS, ARM)
    out = sup.tick(DWELL, (0.0, 0.0, float("nan"), 0.0), LEGS, ARM)
    assert out.mode is Mode.SETTLING
    d = sup.command_legs(DWELL, 0.9, -0.9)
    assert not d.accepted and "wheel 3 at nan" in d.reason


def test_no_measurement_yet_refuses_reconfiguration():
    d = Supervisor.from_description(DESC).command_legs(0.0, 0.9, -0.9)
    assert not d.accepted and "not measured yet" in d.reason


# --- driving ------------------------------------------------------------------------------


def test_idle_to_driving_and_the_twist_is_passed_on():
    sup, t = idle_supervisor()
    d = sup.command_twist(t, 0.2, -0.1, 0.3)
    assert d.accepted and d.reason == "accepted" and d.command == "cmd_vel"
    out = sup.tick(t + 0.01, STILL, LEGS, ARM)
    assert out.mode is Mode.DRIVING and out.twist == (0.2, -0.1, 0.3) and not out.stationary


def test_driving_refuses_legs_and_arm():
    sup, t = driving_supervisor()
    for d in (sup.command_legs(t, 0.9, -0.9), sup.command_arm(t, 0.5, 0.0, 0.0)):
        assert not d.accepted
        assert "commanded to move" in d.reason and "v_x 0.20 m/s" in d.reason
        assert d.reason.endswith("stop before reconfiguring")
    assert sup.last_decision is not None and sup.last_decision.command == "cmd_arm"


def test_driving_to_settling_on_a_zero_twist_then_idle():
    sup, t = driving_supervisor()
    sup.command_twist(t + 0.05, 0.0, 0.0, 0.0)
    out = sup.tick(t + 0.06, (1.0, 1.0, 1.0, 1.0), LEGS, ARM)  # wheels still coasting
    assert out.mode is Mode.SETTLING and out.twist == (0.0, 0.0, 0.0)
    sup.tick(t + 0.1, STILL, LEGS, ARM)
    assert sup.tick(t + 0.1 + DWELL, STILL, LEGS, ARM).mode is Mode.IDLE


def test_settling_to_driving():
    sup = Supervisor.from_description(DESC)
    sup.tick(0.0, STILL, LEGS, ARM)
    assert sup.command_twist(0.1, 0.0, 0.2, 0.0).accepted
    assert sup.tick(0.1, STILL, LEGS, ARM).mode is Mode.DRIVING


def test_non_finite_twist_is_refused():
    sup, t = idle_supervisor()
    for bad in (float("nan"), float("inf")):
        d = sup.command_twist(t, 0.1, bad, 0.0)
        assert not d.accepted and "v_y" in d.reason and "finite" in d.reason
    assert sup.tick(t, STILL, LEGS, ARM).twist == (0.0, 0.0, 0.0)


# --- watchdog -----------------------------------------------------------------------------


def test_watchdog_just_below_keeps_moving_and_just_above_stops():
    sup, t = idle_supervisor()
    sup.command_twist(t, 0.3, 0.0, 0.0)
    out = sup.tick(t + WATCHDOG - 1e-3, STILL, LEGS, ARM)
    assert out.mode is Mode.DRIVING and out.twist == (0.3, 0.0, 0.0) and not out.watchdog_fired
    out = sup.tick(t + WATCHDOG + 1e-3, STILL, LEGS, ARM)
    assert out.twist == (0.0, 0.0, 0.0) and out.watchdog_fired and out.mode is Mode.SETTLING
    assert sup.watchdog_active
    out = sup.tick(t + WATCHDOG + 0.01, STILL, LEGS, ARM)
    assert not out.watchdog_fired and out.twist == (0.0, 0.0, 0.0)  # fires once, stays stopped
    sup.command_twist(t + 0.4, 0.1, 0.0, 0.0)
    assert not sup.watchdog_active
    assert sup.tick(t + 0.41, STILL, LEGS, ARM).twist == (0.1, 0.0, 0.0)


def test_repeated_twists_keep_the_watchdog_fed():
    sup, t = idle_supervisor()
    for k in range(20):  # 20 Hz cmd_vel for 1 s
        now = t + k * 0.05
        sup.command_twist(now, 0.3, 0.0, 0.0)
        assert not sup.tick(now + 0.04, STILL, LEGS, ARM).watchdog_fired


# --- reconfiguration ----------------------------------------------------------------------


def test_idle_to_reconfiguring_refuses_driving_and_completes_within_tolerance():
    sup, t = reconfiguring_supervisor(target=(0.9, -0.9))
    d = sup.command_twist(t, 0.2, 0.0, 0.0)
    assert not d.accepted
    assert "legs are moving" in d.reason and "drive commands wait" in d.reason
    assert f"at {math.degrees(0.5):.1f} deg" in d.reason and f"target {math.degrees(0.9):.1f} deg" in d.reason
    assert sup.command_twist(t, 0.0, 0.0, 0.0).accepted  # a zero twist asks for nothing
    # the legs swing (and their wheels turn with them)
    out = sup.tick(t + 0.1, (2.0, 1.0, 1.0, 2.0), (0.7, -0.7), ARM)
    assert out.mode is Mode.RECONFIGURING and out.leg_targets == (0.9, -0.9)
    assert sup.tick(t + 0.2, (1.0, 0.5, 0.5, 1.0), (0.9 - 1.1 * TOL, -0.9), ARM).mode is Mode.RECONFIGURING
    out = sup.tick(t + 0.3, STILL, (0.9 - 0.9 * TOL, -0.9 + 0.9 * TOL), ARM)
    assert out.mode is Mode.SETTLING  # arrived; the wheels turned, so the dwell restarts
    assert out.leg_targets == (0.9, -0.9)  # and the legs hold there
    assert sup.command_twist(t + 0.3, 0.2, 0.0, 0.0).accepted


def test_reconfiguring_to_idle_when_the_wheels_stayed_still():
    sup, t = reconfiguring_supervisor(target=(0.9, -0.9))
    assert sup.tick(t + DWELL, STILL, (0.9, -0.9), ARM).mode is Mode.IDLE


def test_new_target_while_reconfiguring_is_accepted():
    sup, t = reconfiguring_supervisor(target=(0.9, -0.9))
    sup.tick(t + 0.1, (2.0, 1.0, 1.0, 2.0), (0.7, -0.7), ARM)  # wheels turning with the legs
    assert sup.command_legs(t + 0.1, 1.2, -1.2).accepted
    assert sup.command_arm(t + 0.1, 0.5).accepted
    assert sup.tick(t + 0.2, STILL, (1.2, -1.2), ARM).mode is Mode.RECONFIGURING  # arm not there yet
    assert sup.tick(t + 0.3, STILL, (1.2, -1.2), (0.5, 0.0, 0.0)).mode is not Mode.RECONFIGURING


def test_leg_joint_limits_name_the_leg_the_value_and_the_limit():
    sup, t = idle_supervisor()
    lim1, lim2 = DESC.limits.leg_1, DESC.limits.leg_2
    d = sup.command_legs(t, lim1.hi + 0.1, -0.5)
    assert not d.accepted
    assert d.reason == (
        f"refused: leg 1 target {math.degrees(lim1.hi + 0.1):.1f} deg is outside its joint limits "
        f"[{math.degrees(lim1.lo):.1f}, {math.degrees(lim1.hi):.1f}] deg"
    )
    assert "leg 1 target 189.1 deg" in d.reason and "183.3] deg" in d.reason  # 3.3 rad; limit 3.2 rad
    d = sup.command_legs(t, 0.5, lim2.hi + 0.1)
    assert not d.accepted and "leg 2 target 11.5 deg" in d.reason and "[-183.3, 5.7] deg" in d.reason
    assert sup.command_legs(t, lim1.hi, lim2.lo).accepted  # the limits themselves are allowed


def test_non_finite_leg_targets_are_refused():
    sup, t = idle_supervisor()
    d = sup.command_legs(t, float("inf"), -0.5)
    assert not d.accepted and "leg_1 target is inf" in d.reason and "finite" in d.reason


# --- straight-line guard ------------------------------------------------------------------


def test_straight_line_guard_and_port_transit():
    sup, t = idle_supervisor()
    d = sup.command_legs(t, rad(85), rad(-85))
    assert not d.accepted
    assert "straight-line" in d.reason and "port-transit" in d.reason and "(85.0, -85.0) deg" in d.reason
    assert f"within {DESC.limits.straight_line_guard_deg:.1f} deg" in d.reason
    assert sup.command_legs(t, rad(85), rad(-85), port_transit=True).accepted


def test_straight_line_guard_boundary_and_one_leg_only():
    guard = DESC.limits.straight_line_guard_deg  # 10 deg
    assert guard == 10.0  # the exact boundaries below are written for it
    for phis, refused in (
        ((75, -75), False),
        ((90 - guard - 0.1, -(90 - guard - 0.1)), False),
        ((90 - guard + 0.1, -(90 - guard + 0.1)), True),
        ((90, -90), True),
        ((95, -85), True),
        # the guard is inclusive: radians(80) - pi / 2 is a few ulps beyond radians(10), and must not slip through
        ((80, -80), True),
        ((100, -100), True),
        ((80, -100), True),
        ((100, -80), True),
        ((79.99, -79.99), False),
        ((100.01, -100), False),
        ((80, -79.99), False),
        ((90, 0), False),  # only leg 1 in line
        ((0, -90), False),
    ):
        sup, t = idle_supervisor()
        d = sup.command_legs(t, rad(phis[0]), rad(phis[1]))
        assert d.accepted is not refused, phis
        assert in_straight_line(rad(phis[0]), rad(phis[1]), rad(guard)) is refused


def test_standing_port_transit_mode():
    sup, t = idle_supervisor()
    assert sup.set_port_transit(True).accepted and sup.port_transit
    assert sup.tick(t, STILL, LEGS, ARM).port_transit
    assert sup.command_legs(t, rad(88), rad(-91)).accepted
    sup.tick(t + 0.01, STILL, (rad(88), rad(-91)), ARM)
    sup.set_port_transit(False)
    sup.tick(t + 1.0, STILL, (rad(88), rad(-91)), ARM)
    d = sup.command_legs(t + 1.0, rad(85), rad(-85))
    assert not d.accepted and "straight-line" in d.reason


# --- arm ----------------------------------------------------------------------------------


def test_arm_follows_the_static_only_rule_and_completes():
    sup, t = idle_supervisor()
    assert sup.command_arm(t, rad(45), rad(30), rad(-10)).accepted
    out = sup.tick(t + 0.01, STILL, LEGS, ARM)
    assert out.mode is Mode.RECONFIGURING and out.arm_targets == pytest.approx((rad(45), rad(30), rad(-10)))
    d = sup.command_twist(t + 0.01, 0.1, 0.0, 0.0)
    assert not d.accepted and "arm is moving" in d.reason
    out = sup.tick(t + 0.5, STILL, LEGS, (rad(45) + 0.5 * TOL, rad(30), rad(-10)))
    assert out.mode is not Mode.RECONFIGURING


def test_arm_limits_are_refused_with_degrees():
    sup, t = idle_supervisor()
    d = sup.command_arm(t, rad(45), rad(200), 0.0)
    assert not d.accepted
    assert d.reason == "refused: pan target 200.0 deg is outside its limits [-180.0, 180.0] deg"
    d = sup.command_arm(t, rad(95), 0.0, 0.0)
    assert not d.accepted and "arm_lift target 95.0 deg" in d.reason and "[0.0, 90.0] deg" in d.reason
    d = sup.command_arm(t, 0.1, 0.0, rad(-91))
    assert not d.accepted and "tilt target -91.0 deg" in d.reason
    d = sup.command_arm(t, 0.1, float("nan"), 0.0)
    assert not d.accepted and "pan target is nan" in d.reason


def test_partial_arm_command_keeps_the_other_joints():
    sup, t = idle_supervisor()
    assert sup.command_arm(t, pan=rad(20)).accepted
    out = sup.tick(t + 0.01, STILL, LEGS, ARM)
    assert out.arm_targets == pytest.approx((ARM[0], rad(20), ARM[2]))
    fresh = Supervisor.from_description(DESC)
    fresh.tick(0.0, STILL, LEGS)  # no arm measured
    fresh.tick(DWELL, STILL, LEGS)
    d = fresh.command_arm(DWELL, pan=0.1)
    assert not d.accepted and "arm position not known" in d.reason


# --- e-stop -------------------------------------------------------------------------------


@pytest.mark.parametrize("start", ["idle", "driving", "reconfiguring"])
def test_estop_latches_from_any_mode_until_reset(start):
    sup, t = {"idle": idle_supervisor, "driving": driving_supervisor, "reconfiguring": reconfiguring_supervisor}[
        start
    ]()
    assert sup.estop().accepted and sup.estop_latched
    measured_legs = (0.55, -0.55)
    for k in range(300):  # 3 s without a reset: stays latched and stopped
        out = sup.tick(t + 0.01 * k, STILL, measured_legs, ARM)
        assert out.mode is Mode.ESTOP and out.stop and out.twist == (0.0, 0.0, 0.0)
    for d in (
        sup.command_twist(t + 3, 0.2, 0, 0),
        sup.command_legs(t + 3, 0.9, -0.9),
        sup.command_arm(t + 3, 0.3, 0, 0),
    ):
        assert not d.accepted and d.reason == "refused: e-stop latched; reset to release"
    assert sup.reset().accepted and not sup.estop_latched
    out = sup.tick(t + 3.01, STILL, measured_legs, ARM)
    assert out.mode in (Mode.SETTLING, Mode.IDLE) and not out.stop
    assert out.twist == (0.0, 0.0, 0.0)  # reset does not restart the old twist
    assert out.leg_targets == measured_legs  # nor the old leg target
    assert out.arm_targets is None
    assert sup.command_twist(t + 3.02, 0.1, 0.0, 0.0).accepted
    assert sup.tick(t + 3.03, STILL, measured_legs, ARM).mode is Mode.DRIVING


def test_zero_twist_under_estop_is_harmless():
    sup, t = driving_supervisor()
    sup.estop()
    assert sup.command_twist(t, 0.0, 0.0, 0.0).accepted
    assert sup.tick(t + 0.01, STILL, LEGS, ARM).mode is Mode.ESTOP


# --- time -----------------------------------------------------------------------------------


def test_time_must_be_finite_and_ticks_monotonic():
    sup = Supervisor.from_description(DESC)
    sup.tick(1.0, STILL, LEGS, ARM)
    with pytest.raises(ValueError, match="backwards"):
        sup.tick(0.5, STILL, LEGS, ARM)
    with pytest.raises(ValueError, match="finite"):
        sup.tick(float("nan"), STILL, LEGS, ARM)
    with pytest.raises(ValueError, match="finite"):
        sup.command_twist(float("inf"), 0, 0, 0)
    with pytest.raises(ValueError, match="4 wheel rates"):
        sup.tick(2.0, (0, 0, 0), LEGS, ARM)
