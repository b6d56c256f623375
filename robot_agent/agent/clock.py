"""Clocks for the control loop (wall time on the robot, simulated time in tests and the demo),
and the periodic schedules that run in the loop's time.

A simulated clock advances only when the loop says so, so a run can go faster than real time
(``time_scale`` 0: as fast as the machine allows) or at a multiple of it, with every stamp,
watchdog and dwell time measured in simulated seconds.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

# A paced simulated clock this far behind wall time gives up catching up (s).
MAX_BEHIND_S = 0.1


class Clock(Protocol):
    def now(self) -> float:
        """Seconds, monotonic."""

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        """Wait until now() >= t or stop is set."""


class WallClock:
    """Monotonic seconds aligned to the epoch at start (stamps a ROS tool can read), sleeping for real."""

    def __init__(self) -> None:
        self._offset = time.time() - time.monotonic()

    def now(self) -> float:
        return time.monotonic() + self._offset

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        delay = t - self.now()
        if delay > 0:
            stop.wait(delay)


class SimClock:
    """Simulated seconds from ``start``; sleep_until jumps there, paced by ``time_scale``.

    time_scale 1 runs at real speed, 10 ten times faster, 0 without any pause.
    """

    def __init__(self, start: float = 0.0, time_scale: float = 0.0) -> None:
        if time_scale < 0:
            raise ValueError(f"time scale must be >= 0, got {time_scale}")
        self._t = start
        self.time_scale = time_scale
        self._wall0 = time.monotonic()
        self._sim0 = start
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance_to(self, t: float) -> None:
        with self._lock:
            if t > self._t:
                self._t = t

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        if self.time_scale > 0:
            wall_target = self._wall0 + (t - self._sim0) / self.time_scale
            delay = wall_target - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            elif delay < -MAX_BEHIND_S:
                # Far behind (a stall, or a slow start-up): re-anchor rather than burst to catch up.
                self._wall0, self._sim0 = time.monotonic(), t
        self.advance_to(t)


class Periodic:
    """Due at ``start``, then every 1/rate_hz seconds of loop time; a slot missed is skipped, not
    made up for with a burst."""

    def __init__(self, rate_hz: float, start: float) -> None:
        self.period = 1.0 / rate_hz
        self.next = start

    def due(self, now: float) -> bool:
        """True once per slot: the first call at or after it (which moves on to the next)."""
        if now + 1e-9 < self.next:
            return False
        self.next = max(self.next + self.period, now + self.period * 0.5)
        return True
