"""How far a driven track is from another: the figures of the paper's experiments. Pure numpy.

Poses are rows x = [p_x, p_y, theta, phi_1, phi_2] (m, rad) in one frame, F_I (SPEC 1); an
error is actual minus reference. Headings are compared modulo 2 pi (the error wrapped to
(-pi, pi]), leg angles as they are (joint angles with a 190 deg range never wrap).

- :func:`instant_errors`: the error at each instant of two tracks sampled at the same times,
  what the paper bounds "at any time instant" (Experimental Evaluation: Controllability).
- :func:`absolute_trajectory_error`: ATE as Sturm et al. (2012, the TUM RGB-D benchmark) define
  it: the RMSE of the position residuals after the rigid motion that best lays one track on the
  other (least squares, no scale; in the plane, so SE(2)). Without the alignment it is the plain
  position RMSE. The alignment is the closed form of Umeyama (1991) / Kabsch: with both tracks
  centred, H = sum e_i g_i^T, H = U S V^T, R = V diag(1, det(V U^T)) U^T, t = g_mean - R e_mean.
- :func:`trajectory_error`: a stamped estimate against a stamped truth, the truth interpolated at
  the estimate's stamps (the survey's localization figure, bench/bench_survey.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

N_POSE = 5  # [p_x, p_y, theta, phi_1, phi_2]


def wrapped(angles: np.ndarray) -> np.ndarray:
    """Angles in [-pi, pi) (the magnitude is what the figures use, so -pi and pi are alike)."""
    return np.remainder(np.asarray(angles, dtype=float) + math.pi, 2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class InstantErrors:
    """Per-instant error magnitudes of a track against its reference, one entry per sample."""

    xy: np.ndarray  # m: |(p_x, p_y) - (p_x, p_y)_ref|
    heading: np.ndarray  # rad: |theta - theta_ref| wrapped
    legs: np.ndarray  # rad: the larger of the two legs' |phi - phi_ref|


def _poses(name: str, values: np.ndarray) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != N_POSE:
        raise ValueError(f"{name} must be (n, {N_POSE}) poses [p_x, p_y, theta, phi_1, phi_2], got shape {arr.shape}")
    return arr


def instant_errors(actual: np.ndarray, reference: np.ndarray) -> InstantErrors:
    """The error magnitudes of ``actual`` against ``reference``, both (n, 5) at the same instants."""
    act, ref = _poses("actual", actual), _poses("reference", reference)
    if act.shape != ref.shape:
        raise ValueError(f"actual {act.shape} and reference {ref.shape} must be sampled at the same instants")
    diff = act - ref
    return InstantErrors(
        xy=np.hypot(diff[:, 0], diff[:, 1]),
        heading=np.abs(wrapped(diff[:, 2])),
        legs=np.abs(diff[:, 3:]).max(axis=1),
    )


@dataclass(frozen=True)
class Se2Alignment:
    """p -> R p + t, the rigid motion of the plane that best lays an estimate on a truth."""

    rotation: np.ndarray  # (2, 2), det +1
    translation: np.ndarray  # (2,)

    @property
    def angle(self) -> float:
        return math.atan2(self.rotation[1, 0], self.rotation[0, 0])

    def apply(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation


def _points(name: str, values: np.ndarray) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise ValueError(f"{name} must be (n, >= 2) rows starting [p_x, p_y], got shape {arr.shape}")
    return arr[:, :2]


def se2_alignment(estimate_xy: np.ndarray, truth_xy: np.ndarray) -> Se2Alignment:
    """The rotation and translation minimising sum_i |R e_i + t - g_i|^2 (module docstring)."""
    est, tru = _points("estimate", estimate_xy), _points("truth", truth_xy)
    if est.shape != tru.shape or len(est) == 0:
        raise ValueError(f"estimate {est.shape} and truth {tru.shape} must pair up, at least one point")
    e_mean, g_mean = est.mean(axis=0), tru.mean(axis=0)
    h = (est - e_mean).T @ (tru - g_mean)
    u, _, vt = np.linalg.svd(h)
    # diag(1, d) keeps R a rotation: a reflection would fit a mirrored track better, and is no motion
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return Se2Alignment(r, g_mean - r @ e_mean)


def absolute_trajectory_error(estimate_xy: np.ndarray, truth_xy: np.ndarray, *, align: bool = True) -> float:
    """ATE (m): the RMSE of |e_i - g_i| over paired rows, after the SE(2) alignment if ``align``."""
    est, tru = _points("estimate", estimate_xy), _points("truth", truth_xy)
    if align:
        est = se2_alignment(est, tru).apply(est)
    elif est.shape != tru.shape:
        raise ValueError(f"estimate {est.shape} and truth {tru.shape} must pair up")
    if len(est) == 0:
        return math.nan
    return float(np.sqrt(np.mean(np.sum((est - tru) ** 2, axis=1))))


@dataclass(frozen=True)
class TrackingFigures:
    """One run's figures: the paper's per-instant bounds, RMS and ATE, and where it came to rest."""

    samples: int
    max_xy_m: float
    rms_xy_m: float
    max_heading_rad: float
    max_leg_rad: float
    ate_m: float  # SE(2)-aligned position RMSE
    end_xy_m: float  # the last sample's errors
    end_heading_rad: float

    def within(self, max_xy_m: float, max_heading_rad: float) -> bool:
        """Both per-instant bounds hold at every sample."""
        return self.max_xy_m < max_xy_m and self.max_heading_rad < max_heading_rad


def tracking_figures(actual: np.ndarray, reference: np.ndarray) -> TrackingFigures:
    """The figures of ``actual`` against ``reference``, both (n >= 1, 5) at the same instants."""
    err = instant_errors(actual, reference)
    if len(err.xy) == 0:
        raise ValueError("no samples to take figures of")
    return TrackingFigures(
        samples=len(err.xy),
        max_xy_m=float(err.xy.max()),
        rms_xy_m=float(np.sqrt(np.mean(err.xy**2))),
        max_heading_rad=float(err.heading.max()),
        max_leg_rad=float(err.legs.max()),
        ate_m=absolute_trajectory_error(actual, reference),
        end_xy_m=float(err.xy[-1]),
        end_heading_rad=float(err.heading[-1]),
    )


# --------------------------------------------------------------------------- stamped tracks


@dataclass(frozen=True)
class TrackError:
    samples: int
    rmse_m: float
    max_m: float


def trajectory_error(estimate: np.ndarray, truth: np.ndarray) -> TrackError:
    """Position error of ``estimate`` rows (stamp, x, y, ...) against ``truth`` rows (stamp, x, y, ...),
    the truth interpolated at each estimate stamp within its span; the same frame, no alignment."""
    est = np.asarray(estimate, dtype=float).reshape(-1, np.shape(estimate)[-1] if len(estimate) else 3)
    tru = np.asarray(truth, dtype=float).reshape(-1, np.shape(truth)[-1] if len(truth) else 3)
    if len(est) == 0 or len(tru) < 2:
        return TrackError(0, math.nan, math.nan)
    order = np.argsort(tru[:, 0])
    tru = tru[order]
    inside = (est[:, 0] >= tru[0, 0]) & (est[:, 0] <= tru[-1, 0])
    est = est[inside]
    if len(est) == 0:
        return TrackError(0, math.nan, math.nan)
    tx = np.interp(est[:, 0], tru[:, 0], tru[:, 1])
    ty = np.interp(est[:, 0], tru[:, 0], tru[:, 2])
    err = np.hypot(est[:, 1] - tx, est[:, 2] - ty)
    return TrackError(len(err), float(np.sqrt(np.mean(err**2))), float(err.max()))
