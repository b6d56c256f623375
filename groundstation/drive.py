"""cmd_vel streaming: 20 Hz while the pilot drives, one zero twist when it stops, then silence.

Three sources ask for a twist (body frame: v_x, v_y m/s, yaw rate rad/s):

- *hold*: a held button (or the gamepad's deadman); each report keeps it alive for
  ``hold_timeout_s``, so a browser that freezes or disconnects mid-hold stops the robot;
- *jog*: a fixed-length burst (a fixed step in x, y or yaw);
- *latched*: the "drive enabled" checkbox with the velocity inputs.

The first active one in that order is streamed. When none is active any more, one zero twist
is sent at once and streaming stops (the agent's 300 ms watchdog would stop the robot anyway;
the zero twist makes it immediate). :meth:`stop` clears everything and sends the zero twist now.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

Twist = tuple[float, float, float]
ZERO: Twist = (0.0, 0.0, 0.0)


@dataclass
class _Timed:
    twist: Twist
    until: float


class DriveStreamer:
    def __init__(self, publish: Callable[[Twist], None], *, rate_hz: float = 20.0, hold_timeout_s: float = 0.25,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._publish = publish
        self._period = 1.0 / rate_hz
        self._hold_timeout = hold_timeout_s
        self._clock = clock
        self._lock = threading.Lock()
        self._hold: _Timed | None = None
        self._jog: _Timed | None = None
        self._latched: Twist | None = None
        self._streaming = False
        self._last_sent: Twist | None = None
        self._stop_event = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0

    # -- sources ------------------------------------------------------------------------------

    def hold(self, twist: Twist) -> None:
        with self._lock:
            self._hold = _Timed(twist, self._clock() + self._hold_timeout)
        self._wake.set()

    def jog(self, twist: Twist, duration_s: float) -> None:
        with self._lock:
            self._jog = _Timed(twist, self._clock() + duration_s)
        self._wake.set()

    def set_latched(self, twist: Twist | None) -> None:
        """The latched twist (None: not latched)."""
        with self._lock:
            self._latched = twist
        self._wake.set()

    def stop(self) -> None:
        """Clear every source and send a zero twist now."""
        with self._lock:
            self._hold = self._jog = None
            self._latched = None
            self._streaming = False
            self._last_sent = ZERO
        self._send(ZERO)

    @property
    def active(self) -> Twist | None:
        with self._lock:
            return self._current(self._clock())

    def _current(self, now: float) -> Twist | None:
        if self._hold is not None and now > self._hold.until:
            self._hold = None
        if self._jog is not None and now > self._jog.until:
            self._jog = None
        if self._hold is not None:
            return self._hold.twist
        if self._jog is not None:
            return self._jog.twist
        return self._latched

    # -- the loop -----------------------------------------------------------------------------

    def tick(self) -> Twist | None:
        """Send what is due now; returns what was sent (None: nothing)."""
        with self._lock:
            twist = self._current(self._clock())
            if twist is None:
                if not self._streaming:
                    return None
                self._streaming = False
                twist = ZERO
            else:
                self._streaming = True
            self._last_sent = twist
        self._send(twist)
        return twist

    def _send(self, twist: Twist) -> None:
        self.sent += 1
        self._publish(twist)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="station-cmd-vel", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop_event.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop_event.is_set():
            self.tick()
            next_t += self._period
            now = time.monotonic()
            if next_t < now:
                next_t = now
            if not self._streaming:
                # Idle: wait for a source (or the next period, to expire stale ones).
                self._wake.wait(self._period)
                self._wake.clear()
                next_t = time.monotonic()
            else:
                self._stop_event.wait(max(0.0, next_t - now))
