"""Wheel odometry fused with scan matches: an extended Kalman filter on the base's pose in the map.

State x = (x, y, theta) of base_link in the map, covariance P. Between matches it moves with the
wheel odometry's increment d = o_prev^-1 o (in the base frame), x <- x d, and P grows as the
wheels can be wrong: a standard deviation of ``slip_per_m`` per metre driven along and across,
and ``turn_slip_per_rad`` per radian turned plus ``yaw_per_m`` per metre (a slipping Mecanum
wheel turns the base too). A match z with covariance R updates it as usual (K = P (P + R)^-1),
unless its Mahalanobis distance exceeds ``gate_chi2`` (chi2, 3 dof, p = 0.001): a match that far
from the prediction is believed wrong (a wrong local minimum, a self-similar place such as the
port's tube). R is the match's covariance plus a floor for the map's own error (``map_floor_m``,
``map_floor_rad``), so that a long run of matches does not shrink P below what the map is worth.
P is never inflated to let a rejected match in: odometry's growth of P is what opens the gate.
After ``lost_after`` matches in a row rejected or refused the estimate is "lost".

The ``map -> odom`` correction ROS publishes is c = x o^-1 (odometry's pose o in its own frame):
map -> odom -> base_link is then the estimate, and odom -> base_link stays the smooth odometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import se2
from .scan_matching import Match

FLOOR_SHARE = 0.25  # P's diagonal floor as a share of the map floor's variance (half its sigma)
MISSES_SHOWN = 5  # matches in a row not used before the state says "odometry" (one is no news)


@dataclass(frozen=True)
class FilterConfig:
    slip_per_m: float = 0.05
    turn_slip_per_rad: float = 0.05
    yaw_per_m: float = 0.03
    gate_chi2: float = 16.27
    lost_after: int = 20  # at 10 Hz: 2 s without a believed match
    # What a match's own information cannot see: the map's error where it was laid down (a
    # keyframe placed 1 cm off puts every later match 1 cm off), added to every match's R.
    map_floor_m: float = 0.01
    map_floor_rad: float = math.radians(0.5)


@dataclass(frozen=True)
class FilterHealth:
    """What the operator sees of the estimate."""

    state: str  # "tracking", "odometry" (no match yet or none usable lately) or "lost"
    fitness: float  # of the last match (share of scan points matched)
    rmse_m: float  # of the last match
    covariance: np.ndarray  # (3, 3) of the pose now: m^2, m rad, rad^2
    matches: int  # used
    rejected: int  # gated out or refused
    misses_in_row: int

    @property
    def std(self) -> tuple[float, float, float]:
        """1-sigma of x, y (m) and theta (rad)."""
        d = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        return float(d[0]), float(d[1]), float(d[2])


class PoseFilter:
    """The fused estimate; ``predict`` with each odometry pose, ``update`` with each match."""

    def __init__(self, map_pose: np.ndarray, odom_pose: np.ndarray, config: FilterConfig | None = None,
                 covariance: np.ndarray | None = None) -> None:
        self.config = config or FilterConfig()
        self.x = np.asarray(map_pose, dtype=float)[:3].copy()
        self.P = np.zeros((3, 3)) if covariance is None else np.array(covariance, dtype=float)
        self.odom = np.asarray(odom_pose, dtype=float)[:3].copy()
        self.matches = 0
        self.rejected = 0
        self.misses = 0
        self.last: Match | None = None

    def predict(self, odom_pose: np.ndarray) -> np.ndarray:
        """Move with odometry to ``odom_pose`` (its own frame); returns the predicted map pose."""
        cfg = self.config
        o = np.asarray(odom_pose, dtype=float)[:3]
        d = se2.between(self.odom, o)
        self.odom = o.copy()
        c, s = math.cos(self.x[2]), math.sin(self.x[2])
        f = np.array([[1.0, 0.0, -s * d[0] - c * d[1]], [0.0, 1.0, c * d[0] - s * d[1]], [0.0, 0.0, 1.0]])
        self.x = se2.compose(self.x, d)
        dist = math.hypot(d[0], d[1])
        sd_t = cfg.slip_per_m * dist
        sd_r = cfg.turn_slip_per_rad * abs(d[2]) + cfg.yaw_per_m * dist
        g = np.eye(3)
        g[:2, :2] = se2.rotation(self.x[2])
        q = g @ np.diag([sd_t**2, sd_t**2, sd_r**2]) @ g.T
        self.P = f @ self.P @ f.T + q
        return self.x.copy()

    def update(self, match: Match) -> bool:
        """Fuse one match (taken at the last predicted pose); False if it was not used."""
        self.last = match
        if not match.ok:
            self._missed()
            return False
        nu = np.asarray(match.pose, dtype=float) - self.x
        nu[2] = math.remainder(nu[2], math.tau)
        cfg = self.config
        r = match.covariance + np.diag([cfg.map_floor_m**2, cfg.map_floor_m**2, cfg.map_floor_rad**2])
        s = self.P + r
        if float(nu @ np.linalg.solve(s, nu)) > cfg.gate_chi2:
            self._missed()
            return False
        k = self.P @ np.linalg.inv(s)
        self.x = self.x + k @ nu
        self.x[2] = math.remainder(self.x[2], math.tau)
        ikp = np.eye(3) - k
        self.P = ikp @ self.P @ ikp.T + k @ r @ k.T  # Joseph form: stays symmetric PSD
        # Matches share the map's error, so averaging them does not remove it: P stays at least
        # the floor (the Kalman filter would otherwise believe it to a tenth of a millimetre).
        floor = np.array([cfg.map_floor_m**2, cfg.map_floor_m**2, cfg.map_floor_rad**2]) * FLOOR_SHARE
        self.P[np.diag_indices(3)] = np.maximum(np.diag(self.P), floor)
        self.matches += 1
        self.misses = 0
        return True

    def _missed(self) -> None:
        self.rejected += 1
        self.misses += 1

    def search_radius(self, floor: float, cap: float) -> float:
        """How far a match should look for partners: 4 sigma of the position, in [floor, cap] m."""
        return float(min(cap, max(floor, 4.0 * math.sqrt(max(self.P[0, 0], self.P[1, 1])))))

    def correction(self) -> np.ndarray:
        """map -> odom: (x, y, theta) such that correction o = the estimate."""
        return se2.compose(self.x, se2.inverse(self.odom))

    def health(self) -> FilterHealth:
        last = self.last
        if self.misses >= self.config.lost_after:
            state = "lost"
        elif self.matches == 0 or self.misses >= MISSES_SHOWN:
            state = "odometry"
        else:
            state = "tracking"
        return FilterHealth(state, last.fitness if last else 0.0, last.rmse_m if last and last.ok else 0.0,
                            self.P.copy(), self.matches, self.rejected, self.misses)
