"""5D trajectories of x = [p_x, p_y, theta, phi_1, phi_2] through waypoints (paper: Experimental
Set Up, which used mav_trajectory_generation). Pure numpy.

Each dimension is the exact minimum-derivative piecewise polynomial through the waypoints at
fixed knot times: minimising the integral of the squared r-th derivative (r = 3 jerk, r = 4 snap)
gives degree 2r - 1 pieces, C^(2r-2) at interior knots, here with derivatives 1..r-1 zero at both
ends (start and end at rest). That is one square linear system per trajectory (2r per segment).

Feasibility, as the paper: sample densely, compute u_v = A(x(t)) x'(t) with A depending on theta
and the legs along the way; if the worst ratio w = max |u_i| / u_lim,i exceeds 1 (wheel or leg
rate), scale every segment time by s = w + trajectory_margin and check again, a bounded number of
times. Scaling all times by s is exactly x(t / s) for this problem (the same polynomials in
normalised segment time), so every rate divides by s and one scaling normally suffices; the loop
is kept as the paper has it, with its history reported.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from robot_agent.control.actuation import ActuationModel
from robot_agent.description import RobotDescription
from robot_agent.model.frames import wrap_angle
from robot_agent.model.kinematics import N_STATE, Frame

Derivative = Literal["jerk", "snap"]
DERIVATIVE_ORDER: dict[str, int] = {"jerk": 3, "snap": 4}
ACTUATOR_NAMES = ("wheel 1", "wheel 2", "wheel 3", "wheel 4", "leg 1", "leg 2")


class TrajectoryError(ValueError):
    """Waypoints that give no usable trajectory, or one that cannot be made feasible."""


@dataclass(frozen=True, slots=True)
class TrajectoryConfig:
    """Numbers for planning, from the description: limits, nominal speeds, margin."""

    model: ActuationModel
    u_lim: tuple[float, float, float, float, float, float]
    speed: float  # m/s: nominal speed of the first-guess segment times
    leg_rate: float  # rad/s: nominal leg rate of the first guess
    turn_radius: float  # m: the farthest a wheel can be from F_b, to turn theta into a distance
    margin: float  # the paper's + 0.05
    leg_limits: tuple[tuple[float, float], tuple[float, float]]

    @classmethod
    def from_description(cls, desc: RobotDescription, frame: Frame = "base") -> TrajectoryConfig:
        g, lim = desc.geometry, desc.limits
        return cls(
            model=ActuationModel.from_description(desc, frame),
            u_lim=desc.actuator_limits,  # type: ignore[arg-type]
            speed=desc.control.trajectory_speed,
            leg_rate=lim.leg_rate,
            turn_radius=g.l1 + g.l3,
            margin=desc.control.trajectory_margin,
            leg_limits=((lim.leg_1.lo, lim.leg_1.hi), (lim.leg_2.lo, lim.leg_2.hi)),
        )


@dataclass(frozen=True, slots=True)
class ScalingHistory:
    """The feasibility loop's record: each time scale s applied, and the worst ratio
    max |u_i| / u_lim,i seen at each check (one more check than scalings)."""

    factors: tuple[float, ...]
    peak_ratios: tuple[float, ...]

    @property
    def iterations(self) -> int:
        return len(self.factors)

    @property
    def final_scale(self) -> float:
        """The last s applied (1.0 when the first guess was feasible)."""
        return self.factors[-1] if self.factors else 1.0

    @property
    def total_scale(self) -> float:
        return math.prod(self.factors)


def _falling_factorials(n_coef: int) -> np.ndarray:
    """F[m, j] = j! / (j - m)! (0 for j < m): the m-th derivative of tau^j is F[m, j] tau^(j - m)."""
    f = np.zeros((n_coef, n_coef))
    for m in range(n_coef):
        for j in range(m, n_coef):
            f[m, j] = math.perm(j, m)
    return f


def _basis(tau: np.ndarray, n_coef: int, m: int, fall: np.ndarray) -> np.ndarray:
    """Rows of F[m, j] tau^(j - m) for each tau: (len(tau), n_coef)."""
    tau = np.asarray(tau, dtype=float)
    out = np.zeros((tau.size, n_coef))
    for j in range(m, n_coef):
        out[:, j] = fall[m, j] * tau ** (j - m)
    return out


def minimum_derivative_coefficients(waypoints: np.ndarray, times: np.ndarray, r: int) -> np.ndarray:
    """Coefficients (segments, 2r, dims) in normalised time tau = (t - t_k) / T_k of the piecewise
    polynomial through ``waypoints`` (segments + 1, dims) that minimises the integral of the
    squared r-th derivative, at rest (derivatives 1..r-1 zero) at both ends."""
    n_seg = len(times)
    n_coef = 2 * r
    fall = _falling_factorials(n_coef)
    at0 = np.diag(fall)  # d^m tau^m at tau = 0: m!, the only non-zero term there
    at1 = fall  # d^m tau^j at tau = 1: F[m, j]
    n = n_seg * n_coef
    m_sys = np.zeros((n, n))
    rhs = np.zeros((n, waypoints.shape[1]))
    row = 0

    def col(k: int) -> int:
        return k * n_coef

    for k in range(n_seg):  # positions at both ends of every segment
        m_sys[row, col(k)] = 1.0
        rhs[row] = waypoints[k]
        row += 1
        m_sys[row, col(k) : col(k) + n_coef] = 1.0
        rhs[row] = waypoints[k + 1]
        row += 1
    for m in range(1, r):  # at rest at the start and the end
        m_sys[row, col(0) + m] = at0[m]
        row += 1
        m_sys[row, col(n_seg - 1) : col(n_seg - 1) + n_coef] = at1[m]
        row += 1
    for k in range(n_seg - 1):  # interior knots: derivatives 1..2r-2 continuous (times T_k^m)
        ratio = times[k] / times[k + 1]
        for m in range(1, 2 * r - 1):
            m_sys[row, col(k) : col(k) + n_coef] = at1[m] / math.factorial(m)
            m_sys[row, col(k + 1) + m] = -at0[m] * ratio**m / math.factorial(m)
            row += 1
    assert row == n
    coef = np.linalg.solve(m_sys, rhs)
    return coef.reshape(n_seg, n_coef, waypoints.shape[1])


def unwrap_headings(waypoints: np.ndarray) -> np.ndarray:
    """Waypoints with theta unwrapped, so each step turns the short way (at most pi)."""
    out = np.array(waypoints, dtype=float)
    for k in range(1, len(out)):
        out[k, 2] = out[k - 1, 2] + wrap_angle(out[k, 2] - out[k - 1, 2])
    return out


def first_guess_times(waypoints: np.ndarray, config: TrajectoryConfig) -> np.ndarray:
    """Segment times from the nominal speed (planar distance, and theta as the arc of the farthest
    wheel) and the nominal leg rate, whichever is longest."""
    times = []
    for k in range(len(waypoints) - 1):
        d = waypoints[k + 1] - waypoints[k]
        t = max(
            math.hypot(d[0], d[1]) / config.speed,
            abs(d[2]) * config.turn_radius / config.speed,
            max(abs(d[3]), abs(d[4])) / config.leg_rate,
        )
        if t <= 0.0:
            raise TrajectoryError(f"waypoints {k} and {k + 1} are the same configuration; remove one")
        times.append(t)
    return np.array(times)


@dataclass(frozen=True)
class Trajectory:
    """A planned x(t) from t = 0 to :attr:`duration`; outside that it holds its end points at rest.

    theta is continuous (unwrapped): at a knot it equals the waypoint's heading modulo 2 pi.
    """

    knot_times: np.ndarray  # (segments + 1,)
    coefficients: np.ndarray  # (segments, 2r, 5), in tau = (t - t_k) / T_k
    waypoints: np.ndarray  # (segments + 1, 5), theta unwrapped
    derivative_order: int
    scaling: ScalingHistory
    _knots: list[float] = field(init=False, repr=False)
    _fall: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_knots", self.knot_times.tolist())
        object.__setattr__(self, "_fall", _falling_factorials(self.coefficients.shape[1]))

    @property
    def duration(self) -> float:
        return self._knots[-1]

    @property
    def segment_times(self) -> np.ndarray:
        return np.diff(self.knot_times)

    def _locate(self, t: float) -> tuple[int, float, float]:
        knots = self._knots
        if t <= 0.0:
            return 0, 0.0, knots[1]
        if t >= knots[-1]:
            return len(knots) - 2, 1.0, knots[-1] - knots[-2]
        k = min(bisect.bisect_right(knots, t) - 1, len(knots) - 2)
        seg = knots[k + 1] - knots[k]
        return k, (t - knots[k]) / seg, seg

    def derivative(self, t: float, m: int) -> np.ndarray:
        """The m-th time derivative of x at t (m = 0 is x itself); zero outside [0, duration] for m > 0."""
        if not math.isfinite(t):
            raise ValueError(f"trajectory time must be finite, got {t}")
        if m > 0 and (t < 0.0 or t > self.duration):
            return np.zeros(N_STATE)
        k, tau, seg = self._locate(t)
        row = _basis(np.array([tau]), self.coefficients.shape[1], m, self._fall)[0]
        return (row @ self.coefficients[k]) / seg**m

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(x_d, x_d') at time t."""
        return self.derivative(t, 0), self.derivative(t, 1)

    def sample_dense(self, per_segment: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, x, x') at ``per_segment + 1`` evenly spaced points of every segment, ends included."""
        tau = np.linspace(0.0, 1.0, per_segment + 1)
        n_coef = self.coefficients.shape[1]
        p0 = _basis(tau, n_coef, 0, self._fall)
        p1 = _basis(tau, n_coef, 1, self._fall)
        seg = self.segment_times
        ts = np.concatenate([self.knot_times[k] + tau * seg[k] for k in range(len(seg))])
        xs = np.concatenate([p0 @ c for c in self.coefficients])
        xds = np.concatenate([(p1 @ c) / seg[k] for k, c in enumerate(self.coefficients)])
        return ts, xs, xds


def _peak(traj: Trajectory, config: TrajectoryConfig, per_segment: int) -> tuple[float, int, float, np.ndarray]:
    """Worst |u_i| / u_lim,i over the dense samples: (ratio, actuator, time, sampled x)."""
    ts, xs, xds = traj.sample_dense(per_segment)
    ratios = np.abs(config.model.rates_batch(xs, xds)) / np.asarray(config.u_lim)
    n, i = np.unravel_index(int(np.argmax(ratios)), ratios.shape)
    return float(ratios[n, i]), int(i), float(ts[n]), xs


def plan_trajectory(
    waypoints: Sequence[Sequence[float]] | np.ndarray,
    config: TrajectoryConfig,
    *,
    segment_times: Sequence[float] | None = None,
    derivative: Derivative = "snap",
    samples_per_segment: int = 256,
    max_iterations: int = 8,
) -> Trajectory:
    """A feasible trajectory through ``waypoints`` ((n >= 2, 5): x at each), at rest at both ends.

    ``segment_times`` replaces the first guess. Raises :class:`TrajectoryError` when a waypoint is
    outside the leg limits, the path between waypoints leaves them, or the rates still exceed a
    limit after ``max_iterations`` time scalings.
    """
    if derivative not in DERIVATIVE_ORDER:
        raise ValueError(f"derivative must be one of {sorted(DERIVATIVE_ORDER)}, got {derivative!r}")
    if samples_per_segment < 2 or max_iterations < 0:
        raise ValueError("samples_per_segment must be >= 2 and max_iterations >= 0")
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != N_STATE or len(wp) < 2:
        raise TrajectoryError(f"waypoints must be (n >= 2, {N_STATE}), got shape {wp.shape}")
    if not np.all(np.isfinite(wp)):
        raise TrajectoryError("waypoints contain NaN or infinite values")
    for k, w in enumerate(wp):
        for j, (lo, hi) in enumerate(config.leg_limits):
            if not lo <= w[3 + j] <= hi:
                raise TrajectoryError(
                    f"waypoint {k}: leg {j + 1} at {math.degrees(w[3 + j]):.1f} deg is outside its joint limits "
                    f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg"
                )
    wp = unwrap_headings(wp)
    if segment_times is None:
        times = first_guess_times(wp, config)
    else:
        times = np.asarray(segment_times, dtype=float)
        if times.shape != (len(wp) - 1,) or not np.all(np.isfinite(times) & (times > 0)):
            raise TrajectoryError(f"need {len(wp) - 1} finite positive segment times, got {segment_times!r}")
    r = DERIVATIVE_ORDER[derivative]

    factors: list[float] = []
    ratios: list[float] = []
    while True:
        coef = minimum_derivative_coefficients(wp, times, r)
        knots = np.concatenate([[0.0], np.cumsum(times)])
        traj = Trajectory(knots, coef, wp, r, ScalingHistory(tuple(factors), tuple(ratios)))
        ratio, actuator, t_peak, xs = _peak(traj, config, samples_per_segment)
        ratios.append(ratio)
        if ratio <= 1.0:
            break
        if len(factors) >= max_iterations:
            lim = config.u_lim[actuator]
            raise TrajectoryError(
                f"trajectory still exceeds the {ACTUATOR_NAMES[actuator]} rate limit after {len(factors)} time "
                f"scalings ({ratio * lim:.3g} rad/s at t = {t_peak:.3g} s, limit {lim:.3g} rad/s); "
                "allow more iterations or give longer segment times"
            )
        s = ratio + config.margin  # the paper's s = w / w_max + 0.05
        factors.append(s)
        times = times * s

    for j, (lo, hi) in enumerate(config.leg_limits):
        legs = xs[:, 3 + j]
        if legs.min() < lo or legs.max() > hi:
            raise TrajectoryError(
                f"the trajectory overshoots leg {j + 1}'s joint limits between waypoints "
                f"(reaches {math.degrees(legs.min()):.1f} to {math.degrees(legs.max()):.1f} deg, limits "
                f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg); add waypoints or move them inside"
            )
    return Trajectory(knots, coef, wp, r, ScalingHistory(tuple(factors), tuple(ratios)))
