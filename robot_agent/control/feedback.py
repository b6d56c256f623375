"""Base feedback law and actuator-limit scaling (paper: Control System; SPEC.md section 3).

- Feedback: x_c' = x_d' + K_p (x_d - x), K_p diagonal, the theta error wrapped to (-pi, pi]
  (the legs are joint angles with a 190 deg range: never wrapped).
- Limits: the paper's QP, min ||x' - x_c'||^2 s.t. -u_lim <= A x' <= u_lim and x' parallel to x_c',
  is a 1D problem in x' = beta x_c'; its solution is beta = min(1, min_i u_lim,i / |(A x_c')_i|).

:func:`scale_to_limits` is the general numpy version; :class:`FeedbackController` does one whole
tick (law, A(x) x_c', scaling) with math scalars because it runs at 100 Hz. Both raise
``ValueError`` on non-finite input: a NaN must stop the loop, not reach a servo.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_agent.control.actuation import ActuationModel
from robot_agent.description import RobotDescription
from robot_agent.model.frames import wrap_angle
from robot_agent.model.kinematics import N_INPUT, N_STATE, Frame

THETA = 2  # index of theta in x


def _one_line(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(v):.6g}" for v in values) + "]"


def _require_finite(name: str, values: Sequence[float]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"non-finite {name}: {_one_line(values)}")


def feedback_velocity(
    x: Sequence[float], x_d: Sequence[float], xdot_d: Sequence[float], kp: Sequence[float]
) -> np.ndarray:
    """x_c' = x_d' + K_p (x_d - x) with K_p = diag(kp) and the theta error wrapped."""
    xs, xds, xdds, gains = _as_floats("x", x), _as_floats("x_d", x_d), _as_floats("x_d'", xdot_d), _as_floats("K_p", kp)
    err = [xds[i] - xs[i] for i in range(N_STATE)]
    err[THETA] = wrap_angle(err[THETA])
    return np.array([xdds[i] + gains[i] * err[i] for i in range(N_STATE)])


def _as_floats(name: str, values: Sequence[float] | np.ndarray, n: int = N_STATE) -> list[float]:
    out = values.reshape(-1).tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]
    if len(out) != n:
        raise ValueError(f"{name} must have {n} entries, got {len(out)}")
    _require_finite(name, out)
    return out


@dataclass(frozen=True, slots=True)
class ScaledCommand:
    """The feasible command: x_f' = beta x_c' and u_v = A x_f', every |u_i| <= u_lim,i.

    ``limiting`` is the index of the actuator that sets beta (it sits exactly at its limit), or
    None when x_c' was feasible as it was (beta == 1).
    """

    beta: float
    xdot: np.ndarray
    u: np.ndarray
    limiting: int | None


def _scale(ac: Sequence[float], u_lim: Sequence[float]) -> tuple[float, int | None]:
    beta, limiting = 1.0, None
    for i, rate in enumerate(ac):
        mag = abs(rate)
        if mag > u_lim[i]:  # zero rows and zero commands never bind
            ratio = u_lim[i] / mag
            if ratio < beta:
                beta, limiting = ratio, i
    return beta, limiting


def _feasible_u(ac: Sequence[float], u_lim: Sequence[float], beta: float, limiting: int | None) -> list[float]:
    # beta * ac may overshoot a limit by an ulp; clip so no limit is ever exceeded, and put the
    # binding actuator exactly on its limit (the scaling is maximal).
    u = [min(max(beta * ac[i], -u_lim[i]), u_lim[i]) for i in range(len(ac))]
    if limiting is not None:
        u[limiting] = math.copysign(u_lim[limiting], ac[limiting])
    return u


def scale_to_limits(a: np.ndarray, xdot_c: np.ndarray, u_lim: Sequence[float]) -> ScaledCommand:
    """The closed form of the paper's QP with the parallel constraint: x_f' = beta x_c'.

    beta = min(1, min_i u_lim,i / |(A x_c')_i|) over the rows with (A x_c')_i != 0; a zero command
    (or all-zero rows) gives beta = 1.
    """
    a = np.asarray(a, dtype=float)
    xdot_c = np.asarray(xdot_c, dtype=float)
    lim = np.asarray(u_lim, dtype=float)
    if a.ndim != 2 or xdot_c.shape != (a.shape[1],) or lim.shape != (a.shape[0],):
        raise ValueError(f"shapes do not fit: A {a.shape}, x_c' {xdot_c.shape}, u_lim {lim.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite entry in the actuation matrix A")
    _require_finite("x_c'", xdot_c.tolist())
    if not np.all(np.isfinite(lim) & (lim > 0)):
        raise ValueError(f"actuator limits must be finite and positive: {_one_line(lim.tolist())}")
    ac = (a @ xdot_c).tolist()
    _require_finite("A x_c'", ac)
    lim_list = lim.tolist()
    beta, limiting = _scale(ac, lim_list)
    return ScaledCommand(beta, beta * xdot_c, np.array(_feasible_u(ac, lim_list, beta, limiting)), limiting)


def teleop_reference(
    x: Sequence[float], twist_body: Sequence[float], leg_targets: Sequence[float]
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(x_d, x_d') for driving by a body-frame twist (v_x, v_y, omega) with legs held at targets.

    The base has no position reference (x_d = x there, so the law passes the twist through,
    rotated into F_I); the legs get a position reference and no feed-forward rate.
    """
    theta = float(x[THETA])
    c, s = math.cos(theta), math.sin(theta)
    vx, vy, wz = float(twist_body[0]), float(twist_body[1]), float(twist_body[2])
    x_d = (float(x[0]), float(x[1]), theta, float(leg_targets[0]), float(leg_targets[1]))
    xdot_d = (c * vx - s * vy, s * vx + c * vy, wz, 0.0, 0.0)
    return x_d, xdot_d


@dataclass(frozen=True, slots=True)
class FeedbackController:
    """One control tick: feedback law, u = A(x) x_c' (A rebuilt from x each tick), scaling."""

    model: ActuationModel
    kp: tuple[float, float, float, float, float]
    u_lim: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        if len(self.kp) != N_STATE or len(self.u_lim) != N_INPUT:
            raise ValueError(f"need {N_STATE} gains and {N_INPUT} limits, got {len(self.kp)} and {len(self.u_lim)}")
        if not all(math.isfinite(k) and k >= 0 for k in self.kp):
            raise ValueError(f"gains must be finite and >= 0: {_one_line(self.kp)}")
        if not all(math.isfinite(v) and v > 0 for v in self.u_lim):
            raise ValueError(f"actuator limits must be finite and positive: {_one_line(self.u_lim)}")

    @classmethod
    def from_description(cls, desc: RobotDescription, frame: Frame = "base") -> FeedbackController:
        return cls(ActuationModel.from_description(desc, frame), desc.control.kp, desc.actuator_limits)  # type: ignore[arg-type]

    def tick(self, x: Sequence[float], x_d: Sequence[float], xdot_d: Sequence[float]) -> ScaledCommand:
        """u_v within the actuator limits for the state x and the reference (x_d, x_d')."""
        xs, xds, xdds = _as_floats("x", x), _as_floats("x_d", x_d), _as_floats("x_d'", xdot_d)
        kp = self.kp
        xc = [xdds[i] + kp[i] * (xds[i] - xs[i]) for i in range(N_STATE)]
        xc[THETA] = xdds[THETA] + kp[THETA] * wrap_angle(xds[THETA] - xs[THETA])
        _require_finite("x_c'", xc)  # finite inputs can still overflow
        ac = self.model.rates(xs, xc)
        _require_finite("A x_c'", ac)
        beta, limiting = _scale(ac, self.u_lim)
        u = _feasible_u(ac, self.u_lim, beta, limiting)
        return ScaledCommand(beta, np.array([beta * v for v in xc]), np.array(u), limiting)

    def stopped(self) -> ScaledCommand:
        """The all-zero command (e-stop): nothing moves."""
        return ScaledCommand(1.0, np.zeros(N_STATE), np.zeros(N_INPUT), None)
