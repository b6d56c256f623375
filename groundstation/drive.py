"""cmd_vel streaming: 20 Hz while the pilot drives, one zero twist when it stops, then silence.

Four sources ask for a twist (body frame: v_x, v_y m/s, yaw rate rad/s):

- *steer*: the keys or the pad's deadman held in the pilot's input page; each report keeps it
  alive for ``steer_timeout_s``, and a release (None) ends it at once;
- *hold*: the held "Hold to drive" button; each report keeps it alive for ``hold_timeout_s``,
  so a browser that freezes or disconnects mid-hold stops the robot;
- *jog*: a fixed-length burst (a fixed step in x, y or yaw);
- *latched*: the "drive enabled" checkbox with the velocity inputs.

The first active one in that order is streamed. When none is active any more, one zero twist
is sent at once and streaming stops (the agent's 300 ms watchdog would stop the robot anyway;
the zero twist makes it immediate). :meth:`stop` clears everything and sends the zero twist now.

``permit`` (the pilot's heartbeat) is asked on every tick: while it says no, every source is
dropped at once (and ``on_denied`` told), so no drive mode outlives the pilot's browser.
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
                 steer_timeout_s: float = 0.6, permit: Callable[[], bool] = lambda: True,
                 on_denied: Callable[[], None] | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self._publish = publish
        self._period = 1.0 / rate_hz
        self._hold_timeout = hold_timeout_s
        self._steer_timeout = steer_timeout_s
        self._permit = permit
        self._on_denied = on_denied
        self._clock = clock
        self._lock = threading.Lock()
        self._steer: _Timed | None = None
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

    def steer(self, twist: Twist | None) -> None:
        """The input page's twist (None: released, which ends it now)."""
        with self._lock:
            was = self._steer.twist if self._steer is not None else None
            self._steer = None if twist is None else _Timed(twist, self._clock() + self._steer_timeout)
        if twist != was:  # a change is streamed at once; a renewal only keeps it alive
            self._wake.set()

    def hold(self, twist: Twist) -> None:
        with self._lock:
            was = self._hold.twist if self._hold is not None else None
            self._hold = _Timed(twist, self._clock() + self._hold_timeout)
        if twist != was:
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
            self._steer = self._hold = self._jog = None
            self._latched = None
            self._streaming = False
            self._last_sent = ZERO
        self._send(ZERO)

    @property
    def active(self) -> Twist | None:
        with self._lock:
            return self._current(self._clock())

    def _current(self, now: float) -> Twist | None:
        if self._steer is not None and now > self._steer.until:
            self._steer = None
        if self._hold is not None and now > self._hold.until:
            self._hold = None
        if self._jog is not None and now > self._jog.until:
            self._jog = None
        if self._steer is not None:
            return self._steer.twist
        if self._hold is not None:
            return self._hold.twist
        if self._jog is not None:
            return self._jog.twist
        return self._latched

    # -- the loop -----------------------------------------------------------------------------

    def tick(self) -> Twist | None:
        """Send what is due now; returns what was sent (None: nothing)."""
        permitted = self._permit()
        denied = False
        with self._lock:
            if not permitted and any(s is not None for s in (self._steer, self._hold, self._jog, self._latched)):
                self._steer = self._hold = self._jog = None
                self._latched = None
                denied = True
            twist = self._current(self._clock())
            if twist is None:
                if self._streaming:
                    self._streaming = False
                    twist = ZERO
            else:
                self._streaming = True
            if twist is not None:
                self._last_sent = twist
        if twist is not None:
            self._send(twist)
        if denied and self._on_denied is not None:
            self._on_denied()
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
            # Idle: wait for a source (or the next period, to expire stale ones). Streaming: the next
            # period, or sooner when a source changes (a release is sent at once, not 50 ms later).
            woken = self._wake.wait(self._period if not self._streaming else max(0.0, next_t - now))
            self._wake.clear()
            if woken or not self._streaming:
                next_t = time.monotonic()
