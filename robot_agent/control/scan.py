"""Stop-and-scan: sweep the pan unit at a set rate, then return to where it was (as deployed).

Pure: the loop asks :meth:`PanSweep.target` for the pan goal at each tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class PanSweep:
    """Pan from ``start`` to ``pan_from``, sweep to ``pan_to`` at ``rate``, then back to ``start``."""

    t0: float
    start: float
    pan_from: float
    pan_to: float
    rate: float  # rad/s, > 0

    def __post_init__(self) -> None:
        if not (self.rate > 0 and math.isfinite(self.rate)):
            raise ValueError(f"scan rate must be a positive number of rad/s, got {self.rate}")

    @property
    def legs(self) -> tuple[float, float, float]:
        """Durations of the three moves: to the start of the sweep, the sweep, and back."""
        return (
            abs(self.pan_from - self.start) / self.rate,
            abs(self.pan_to - self.pan_from) / self.rate,
            abs(self.start - self.pan_to) / self.rate,
        )

    @property
    def duration(self) -> float:
        return sum(self.legs)

    def _along(self, a: float, b: float, t: float, span: float) -> float:
        return b if span <= 0 else a + (b - a) * min(max(t / span, 0.0), 1.0)

    def target(self, now: float) -> float:
        t = now - self.t0
        d1, d2, d3 = self.legs
        if t < d1:
            return self._along(self.start, self.pan_from, t, d1)
        if t < d1 + d2:
            return self._along(self.pan_from, self.pan_to, t - d1, d2)
        return self._along(self.pan_to, self.start, t - d1 - d2, d3)

    def sweeping(self, now: float) -> bool:
        """True during the measured sweep (the part a 3D map should keep)."""
        d1, d2, _ = self.legs
        return d1 <= now - self.t0 < d1 + d2

    def done(self, now: float) -> bool:
        return now - self.t0 >= self.duration
