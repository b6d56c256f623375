"""The collimated CZT gamma detector of SPEC section 6 (Kromek GR1 class): its response, pure.

For a detector at p with boresight b (the detector's +x, a unit vector) and a Cs-137 point source
at s of activity A (Bq):

    r    = |s - p|,   psi = angle(b, s - p)
    R    = floor + (1 - floor) * exp(-4 ln2 psi^2 / fwhm^2)         angular response, R(0) = 1,
                                                                    R(fwhm / 2) = (1 + floor) / 2
    flux = A * y / (4 pi r^2)                                       photons / m^2 / s, y = 0.851
    n_s  = flux * (face area * efficiency) * R * exp(-sum_m mu_m L_m)

with the path lengths L_m inside each material from the ray caster. The true rate is
n = background_cps + sum_s n_s; the recorded rate with non-paralysable dead time tau is
m = n / (1 + n tau) (-> 1/tau as n grows); the counts in an interval dt are Poisson(m dt) (capped
at dt / tau, the most a dead-time-limited detector can record) and the live time is dt minus tau
per recorded count, so counts / live time estimates n.

No world and no I/O here: the simulator (robot_agent.sim.gamma) attenuates along its rays and
samples counts, and the station's source estimator fits exactly the same equations. The crystal is
a cube: face area = volume^(2/3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_agent.description import GammaDetector

CS137_GAMMA_YIELD = 0.851  # 662 keV photons per Cs-137 decay (via Ba-137m)
CM2_TO_M2 = 1e-4


@dataclass(frozen=True, slots=True)
class GammaReading:
    """One counting interval: counts in interval_s, live_time_s of it, the detector's pose (odom)."""

    stamp: float
    counts: int
    live_time_s: float
    interval_s: float
    position: np.ndarray  # (3,) detector, m
    boresight: np.ndarray  # (3,) unit vector, the detector's +x


@dataclass(frozen=True, slots=True)
class DetectorParams:
    """The numbers of the detector model, from the description's [sensors.gamma]."""

    face_area_m2: float
    efficiency: float
    fwhm_rad: float
    floor: float
    background_cps: float
    dead_time_s: float

    @classmethod
    def from_spec(cls, spec: GammaDetector) -> DetectorParams:
        return cls(
            face_area_m2=spec.crystal_cm3 ** (2.0 / 3.0) * CM2_TO_M2,
            efficiency=spec.efficiency,
            fwhm_rad=math.radians(spec.collimator_fwhm_deg),
            floor=spec.off_axis_floor,
            background_cps=spec.background_cps,
            dead_time_s=spec.dead_time_s,
        )

    @property
    def effective_area_m2(self) -> float:
        return self.face_area_m2 * self.efficiency

    @property
    def min_distance_m(self) -> float:
        """Closer than half the crystal's side the point-source model is meaningless: clamp r."""
        return math.sqrt(self.face_area_m2) / 2


def angular_response(psi: np.ndarray, fwhm_rad: float, floor: float) -> np.ndarray:
    """floor + (1 - floor) exp(-4 ln2 psi^2 / fwhm^2): 1 on axis, (1 + floor)/2 at psi = fwhm/2."""
    psi = np.asarray(psi, dtype=float)
    return floor + (1.0 - floor) * np.exp(-4.0 * math.log(2.0) * psi**2 / fwhm_rad**2)


def off_axis_angle(boresights: np.ndarray, to_source: np.ndarray) -> np.ndarray:
    """Angle (rad) between each boresight and each detector-to-source vector, (N,)."""
    b = np.asarray(boresights, dtype=float).reshape(-1, 3)
    v = np.asarray(to_source, dtype=float).reshape(-1, 3)
    nb = np.linalg.norm(b, axis=1)
    if np.any(nb == 0):
        raise ValueError("a boresight is the zero vector")
    nv = np.maximum(np.linalg.norm(v, axis=1), 1e-300)
    cos = np.einsum("ij,ij->i", b, v) / (nb * nv)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def response(
    detector_positions: np.ndarray,
    boresights: np.ndarray,
    source_pos: np.ndarray,
    activity_bq: float,
    transmission: np.ndarray | None = None,
    *,
    params: DetectorParams,
) -> np.ndarray:
    """True count rate (counts/s) due to one source at each detector pose, (N,).

    No background, no dead time (add the background and apply :func:`recorded_rate` for what the
    detector records). ``transmission`` is exp(-sum mu L) per pose, (N,), or None for free space.
    """
    p = np.asarray(detector_positions, dtype=float).reshape(-1, 3)
    b = np.broadcast_to(np.asarray(boresights, dtype=float).reshape(-1, 3), p.shape)
    v = np.asarray(source_pos, dtype=float).reshape(1, 3) - p
    r = np.maximum(np.linalg.norm(v, axis=1), params.min_distance_m)
    psi = off_axis_angle(b, v)
    flux = activity_bq * CS137_GAMMA_YIELD / (4.0 * math.pi * r**2)
    rate = flux * params.effective_area_m2 * angular_response(psi, params.fwhm_rad, params.floor)
    if transmission is not None:
        rate = rate * np.broadcast_to(np.asarray(transmission, dtype=float), rate.shape)
    return rate


def recorded_rate(true_rate: np.ndarray | float, dead_time_s: float) -> np.ndarray | float:
    """Non-paralysable dead time: m = n / (1 + n tau)."""
    return true_rate / (1.0 + np.asarray(true_rate) * dead_time_s) if dead_time_s > 0 else true_rate
