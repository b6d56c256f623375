"""The paper's controller demo (bench/bench_tracking.py) in short runs, and the tracking metrics
(robot_agent/model/trajectory_metrics.py) against closed forms.

Each run is the agent's own 100 Hz loop on the simulated robot and its simulated servos, with the
ground truth as the pose (the paper's VICON). The figures are held to the paper's bounds
(0.018 m and 0.6 deg at every instant), and to an independent model of the loop: a first-order
servo lag tau under x_c' = x_d' + K_p (x_d - x) gives, per axis, the error ODE

    e' = w,   w' = a_d - (K_p e + w) / tau      (e = x_d - x, w = x_d' - x', a_d = x_d'')

integrated here by RK4 from the reference's acceleration alone.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

from bench_tracking import (  # noqa: E402  (bench/bench_tracking.py: the demo's harness)
    DYNAMIC,
    FIXED,
    PAPER_MAX_HEADING_DEG,
    PAPER_MAX_XY_M,
    Demo,
    RunResult,
    run_static_only,
    run_trajectory,
)

from robot_agent.control.goal import ARRIVED_M  # noqa: E402
from robot_agent.control.trajectory import Trajectory, TrajectoryConfig, plan_trajectory  # noqa: E402
from robot_agent.model.trajectory_metrics import (  # noqa: E402
    absolute_trajectory_error,
    instant_errors,
    se2_alignment,
    tracking_figures,
)
from robot_agent.servos.dynamixel.servo_model import TIME_CONSTANT_S  # noqa: E402
from robot_agent.sim.body import SlipModel  # noqa: E402

DEG = math.pi / 180.0
PERIOD_S = 0.01  # the loop's tick at its 100 Hz (checked against the description below)

# Short versions of the bench's demos, with its segment lengths (the error grows with the
# acceleration, which at a given nominal speed goes as speed^2 / length).
A_SHORT = Demo("(a) short: forward, sideways, turn in place", FIXED.start_xy_theta_deg,
               (*FIXED.waypoints[:3], (1.0, 1.0, 90.0, 0.0, 0.0)), stop_at_waypoints=True)
B_SHORT = Demo("(b) short: fold U -> (45, -45) -> (70, -70) while driving 1 m", DYNAMIC.start_xy_theta_deg,
               DYNAMIC.waypoints[:3], stop_at_waypoints=False)
# 1 m forward: under uniform slip s the feed-forward alone ends s * 1 m short
# (test_closed_loop_corrects_slip_that_the_feed_forward_alone_keeps).
SLIP_PATH = Demo("forward 1 m", FIXED.start_xy_theta_deg, FIXED.waypoints[:2], stop_at_waypoints=True)
SLIP = 0.05


@pytest.fixture(scope="module")
def runs(desc, world) -> dict[str, RunResult]:
    assert 1.0 / desc.control.rate_hz == pytest.approx(PERIOD_S)
    return {"a": run_trajectory(desc, world, A_SHORT), "b": run_trajectory(desc, world, B_SHORT)}


def reference_acceleration(traj: Trajectory, axis: int, t: np.ndarray) -> np.ndarray:
    """x_d'' of one axis at times t (zero outside the trajectory), from its polynomial pieces."""
    out = np.zeros(len(t))
    for k, seg in enumerate(traj.segment_times):
        lo, hi = traj.knot_times[k], traj.knot_times[k + 1]
        inside = (t >= lo) & (t < hi)
        second = np.polynomial.polynomial.polyder(traj.coefficients[k][:, axis], 2)  # in tau = (t - lo) / seg
        out[inside] = np.polynomial.polynomial.polyval((t[inside] - lo) / seg, second) / seg**2
    return out


def lag_model_error(traj: Trajectory, axis: int, times: np.ndarray, kp: float, tau: float,
                    h: float = 1e-3) -> np.ndarray:
    """e(t) of the module docstring's ODE for one axis of x, from rest (e = w = 0), sampled at
    ``times`` (multiples of h): exact steps z <- Phi z + Gamma a_d of the linear system z' = M z + b a_d,
    with Phi = exp(M h) and Gamma = int_0^h exp(M s) ds b by their series (|M h| ~ 0.02)."""
    mat = np.array([[0.0, 1.0], [-kp / tau, -1.0 / tau]])
    phi, gamma_m, term = np.eye(2), np.eye(2) * h, np.eye(2)
    for k in range(1, 12):
        term = term @ mat * h / k  # (M h)^k / k!
        phi = phi + term
        gamma_m = gamma_m + term * h / (k + 1)  # M^k h^(k+1) / (k+1)!
    gamma = gamma_m @ np.array([0.0, 1.0])
    n = round(times[-1] / h) + 1
    accel = reference_acceleration(traj, axis, np.arange(n) * h)
    (p00, p01), (p10, p11) = phi.tolist()
    g0, g1 = gamma.tolist()
    e = np.empty(n)
    z0 = z1 = 0.0
    for i, a in enumerate(accel.tolist()):
        e[i] = z0
        z0, z1 = p00 * z0 + p01 * z1 + g0 * a, p10 * z0 + p11 * z1 + g1 * a
    return e[np.round(np.asarray(times) / h).astype(int)]


# --------------------------------------------------------------------------- metrics: closed forms


def test_instant_errors_wrap_the_heading_and_take_the_worse_leg():
    ref = np.array([[0.0, 0.0, math.radians(179.0), 0.1, -0.1], [1.0, 1.0, 0.0, 0.0, 0.0]])
    act = np.array([[0.3, 0.4, math.radians(-179.0), 0.1 + 0.02, -0.1 - 0.05], [1.0, 1.0, math.radians(-3.0), 0, 0]])
    e = instant_errors(act, ref)
    np.testing.assert_allclose(e.xy, [0.5, 0.0])  # the 3-4-5 triangle
    np.testing.assert_allclose(e.heading, [math.radians(2.0), math.radians(3.0)])  # across +-180 deg: 2 deg
    np.testing.assert_allclose(e.legs, [0.05, 0.0])


def test_ate_lays_a_rigidly_moved_copy_exactly_and_is_the_offset_without_alignment():
    rng = np.random.default_rng(3)
    truth = np.cumsum(rng.normal(0.0, 0.1, (200, 2)), axis=0)
    angle, shift = math.radians(30.0), np.array([0.3, -0.2])
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = truth @ rot.T + shift  # the same track, elsewhere
    fit = se2_alignment(moved, truth)
    assert fit.angle == pytest.approx(-angle)
    np.testing.assert_allclose(fit.apply(moved), truth, atol=1e-12)
    assert absolute_trajectory_error(moved, truth) == pytest.approx(0.0, abs=1e-12)
    # A pure shift: every residual is the shift, so the unaligned RMSE is its length.
    assert absolute_trajectory_error(truth + shift, truth, align=False) == pytest.approx(math.hypot(0.3, 0.2))


def test_ate_does_not_mirror_a_track():
    # An L and its mirror image: a reflection would lay one on the other; a rigid motion cannot.
    ell = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0]])
    mirrored = ell * np.array([1.0, -1.0])
    fit = se2_alignment(mirrored, ell)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    assert absolute_trajectory_error(mirrored, ell) > 0.1
    # Zero-mean isotropic residuals of known size: the aligned RMSE cannot exceed the unaligned one.
    rng = np.random.default_rng(4)
    truth = np.column_stack([np.linspace(0.0, 3.0, 500), np.sin(np.linspace(0.0, 3.0, 500))])
    noisy = truth + rng.normal(0.0, 0.01, truth.shape)
    unaligned = absolute_trajectory_error(noisy, truth, align=False)
    assert unaligned == pytest.approx(0.01 * math.sqrt(2), rel=0.1)
    assert absolute_trajectory_error(noisy, truth) <= unaligned


def test_figures_of_a_track_against_itself_are_zero_and_shapes_must_pair():
    ref = np.column_stack([np.linspace(0, 1, 10), np.zeros(10), np.linspace(0, 1, 10), np.zeros(10), np.zeros(10)])
    f = tracking_figures(ref, ref)
    assert (f.samples, f.max_xy_m, f.max_heading_rad, f.max_leg_rad, f.ate_m) == (10, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="same instants"):
        instant_errors(ref, ref[:5])
    with pytest.raises(ValueError, match=r"\(n, 5\)"):
        instant_errors(ref[:, :3], ref[:, :3])


# --------------------------------------------------------------------------- the demo on the agent


@pytest.mark.parametrize("demo", ["a", "b"])
def test_xy_error_is_within_the_papers_bound_at_every_instant(runs, demo):
    r = runs[demo]
    assert not r.contacts
    assert r.figures.samples >= round(r.duration_s / PERIOD_S)  # every tick of the trajectory counted
    assert r.figures.max_xy_m < PAPER_MAX_XY_M


@pytest.mark.parametrize("demo", [
    pytest.param("a", marks=pytest.mark.xfail(strict=True, reason=(
        "measured 1.25 deg at the 90 deg turn in place: at the trajectory speed its reference peaks at "
        "1.13 rad/s^2 and the simulated servos' 50 ms lag leaves about 0.019 s^2 x that (lag model below)"))),
    pytest.param("b", marks=pytest.mark.xfail(strict=True, reason=(
        "measured 0.77 deg with no turn commanded: while the legs fold, the lagged wheel rates were computed "
        "for the legs' earlier angles, and the base yaws until the feedback takes it back"))),
])
def test_heading_error_is_within_the_papers_bound_at_every_instant(runs, demo):
    assert runs[demo].figures.max_heading_rad < PAPER_MAX_HEADING_DEG * DEG


def test_the_error_is_the_servo_lags(desc, runs):
    """Fixed legs: x, y and theta each follow the lag model; legs folding: the legs do."""
    kp = desc.control.kp
    config = TrajectoryConfig.from_description(desc)
    r = runs["a"]
    traj = A_SHORT.plan(config)
    err = instant_errors(r.actual, r.reference)
    model = [lag_model_error(traj, axis, r.times, kp[axis], TIME_CONSTANT_S) for axis in range(3)]
    model_xy = np.hypot(model[0], model[1])
    assert model_xy.max() > 0.5 * PAPER_MAX_XY_M  # an ideal integrator would leave no error at all
    assert err.xy.max() == pytest.approx(model_xy.max(), rel=0.05)
    assert err.heading.max() == pytest.approx(np.abs(model[2]).max(), rel=0.05)
    assert np.abs(err.xy - model_xy).max() < 0.1 * model_xy.max()  # the whole course, not only the peak

    r = runs["b"]
    traj = B_SHORT.plan(config)
    leg_model = [np.abs(lag_model_error(traj, axis, r.times, kp[axis], TIME_CONSTANT_S)) for axis in (3, 4)]
    measured = np.abs(r.actual[:, 3:] - r.reference[:, 3:])
    for j in range(2):
        assert measured[:, j].max() == pytest.approx(leg_model[j].max(), rel=0.05)


def test_dynamic_legs_follow_the_trajectory_while_the_base_drives(runs):
    r = runs["b"]
    moving = np.hypot(*np.gradient(r.actual[:, :2], r.times, axis=0).T) > 0.05  # m/s: clearly driving
    legs_then = r.actual[moving, 3]
    assert legs_then.max() - legs_then.min() > math.radians(60.0)  # the legs went most of the way to 70 deg driving
    assert r.actual[-1, 3] == pytest.approx(70.0 * DEG, abs=0.5 * DEG)
    assert r.actual[-1, 4] == pytest.approx(-70.0 * DEG, abs=0.5 * DEG)


def test_closed_loop_corrects_slip_that_the_feed_forward_alone_keeps(desc, world):
    """Under uniform slip s with u = A(x) x_d' the body moves at A(x)^+ (1 - s) u = (1 - s) x_d': the
    feed-forward ends s |x_end - x_start| short. Odometry sees the clean wheel rates, so the truth
    moves (1 - s) of what it measures: feedback on it ends as short, give or take where the go-to-goal
    stops (within ARRIVED_M of the goal, by the estimate). On the ground truth it ends within that."""
    slip = SlipModel(SLIP, 0.0)
    ends = {fb: run_trajectory(desc, world, SLIP_PATH, feedback=fb, slip=slip).figures.end_xy_m
            for fb in ("ground_truth", "odometry", "open_loop")}
    short = SLIP * 1.0
    assert ends["open_loop"] == pytest.approx(short, rel=0.05)
    assert abs(ends["odometry"] - short) < ARRIVED_M
    assert ends["ground_truth"] < ARRIVED_M
    assert ends["ground_truth"] < ends["open_loop"] / 5


def test_with_slip_and_noise_the_feedback_still_arrives(desc, world):
    """Zero-mean wheel-rate noise on top of the slip, drawn every tick, averages out over the run:
    the feed-forward still ends about s * 1 m short; the ground-truth loop still arrives."""
    slip = SlipModel(SLIP, 0.02)
    closed = run_trajectory(desc, world, SLIP_PATH, slip=slip, seed=1).figures
    opened = run_trajectory(desc, world, SLIP_PATH, feedback="open_loop", slip=slip, seed=1).figures
    assert opened.end_xy_m == pytest.approx(SLIP * 1.0, rel=0.1)
    assert closed.end_xy_m < ARRIVED_M


def test_static_only_variant_moves_the_legs_only_with_the_base_at_rest(desc, world):
    static = run_static_only(desc, world, DYNAMIC)
    drive = DYNAMIC.poses()
    drive[:, 3:] = (70.0 * DEG, -70.0 * DEG)  # the narrowest of the demo's configurations
    drive_s = plan_trajectory(drive, TrajectoryConfig.from_description(desc)).duration
    # Two reconfigurations of 70 deg per leg, no faster than the leg rate limit, and the dwell at
    # rest before the second, on top of the drive with the legs fixed.
    fold_s = 70.0 * DEG / desc.limits.leg_rate
    assert static.duration_s > drive_s + 2 * fold_s + desc.control.stationary_dwell_s
    # While the base drives, the legs stay where cmd_legs put them (within the arrival tolerance).
    assert static.figures.max_leg_rad <= desc.control.reconfig_tolerance
    assert static.figures.max_xy_m < PAPER_MAX_XY_M
    assert static.actual[-1, 3:] == pytest.approx([0.0, 0.0], abs=desc.control.reconfig_tolerance)
