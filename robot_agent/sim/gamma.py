"""The gamma detector in a simulated world: the response of robot_agent.model.detector,
attenuated along rays through the world's solids (path length inside each material from the ray
caster), with Poisson counts and dead-time-limited live time.
"""

from __future__ import annotations

import numpy as np

from robot_agent.description import GammaDetector
from robot_agent.model.detector import DetectorParams, recorded_rate, response
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world import World


class GammaModel:
    """The detector in a world: its sources, attenuated along rays through the world's solids."""

    def __init__(self, world: World, raycaster: Raycaster, spec: GammaDetector) -> None:
        self.world = world
        self.raycaster = raycaster
        self.spec = spec
        self.params = DetectorParams.from_spec(spec)

    def true_rates(self, positions: np.ndarray, boresights: np.ndarray) -> np.ndarray:
        """True rate n (counts/s, background included, before dead time) at each pose, (N,)."""
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        b = np.broadcast_to(np.asarray(boresights, dtype=float).reshape(-1, 3), p.shape)
        n = np.full(len(p), self.params.background_cps)
        for src in self.world.sources:
            trans = self.raycaster.transmission(p, np.broadcast_to(src.position, p.shape))
            n += response(p, b, src.position, src.activity_bq, trans, params=self.params)
        return n

    def true_rate(self, p: np.ndarray, b: np.ndarray) -> float:
        """True rate n (counts/s) at one pose: background plus every source, attenuated."""
        return float(self.true_rates(p, b)[0])

    def expected_rate(self, p: np.ndarray, b: np.ndarray) -> float:
        """Expected recorded rate m (counts/s) at one pose, after dead time."""
        return float(recorded_rate(self.true_rate(p, b), self.params.dead_time_s))

    def sample(self, p: np.ndarray, b: np.ndarray, dt: float, rng: np.random.Generator) -> tuple[int, float]:
        """Counts recorded in an interval of dt seconds and the live time (s) of that interval."""
        if dt <= 0:
            raise ValueError(f"interval must be positive, got {dt}")
        m = self.expected_rate(p, b)
        counts = int(rng.poisson(m * dt))
        tau = self.params.dead_time_s
        if tau > 0:  # at saturation Poisson(m dt) could exceed what a dead-time-limited detector records
            counts = min(counts, int(dt / tau))
        return counts, dt - counts * tau
