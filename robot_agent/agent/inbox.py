"""How commands reach the loop: the e-stop latch, bounded mailboxes, and rate-limited replies.

Commands arrive in Zenoh's threads while the loop runs at 100 Hz; a flood of them (garbage or
not) must neither stall the loop nor delay a stop:

- :class:`EstopLatch`: an e-stop (or an estop payload that cannot be read) latches here, in the
  arriving thread, and the agent stops the wheels from that thread at once. Only the loop
  releases it, and only for a release that arrived after the newest stop (``generation``).
- :class:`LocalMailbox`: the newest few commands of one topic, oldest dropped when full (the
  in-process twin of :class:`robot_agent.wire.session.Mailbox`, which Zenoh itself bounds).
  The loop takes at most a fixed budget of commands per tick.
- :class:`TokenBucket`: at most so many immediate status replies per second.

Pure threading and bookkeeping: no I/O here.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from robot_agent.wire.session import Received

# Echoed text (a joint name, a decoder's complaint) is cut to this many characters.
ECHO_CHARS = 300


def clip(text: str, limit: int = ECHO_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how much was left out."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"


@dataclass(frozen=True, slots=True)
class Arrival(Received):
    """A command taken for the loop: the message (or its decoding error), and the e-stop
    generation when it arrived (a release is honoured only if no stop came after it)."""

    generation: int = 0


class LocalMailbox:
    """The newest ``capacity`` arrivals of one topic; appends never block and never grow."""

    def __init__(self, capacity: int) -> None:
        self._items: deque[Arrival] = deque(maxlen=capacity)

    def put(self, arrival: Arrival) -> None:
        self._items.append(arrival)  # deque.append is atomic: callable from any thread

    def take(self, limit: int) -> list[Arrival]:
        out: list[Arrival] = []
        while len(out) < limit:
            try:
                out.append(self._items.popleft())
            except IndexError:
                break
        return out


class EstopLatch:
    """The software e-stop's latch, set from any thread, released only by the loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latched = False
        self._generation = 0
        self.reason = ""

    @property
    def latched(self) -> bool:
        return self._latched

    @property
    def generation(self) -> int:
        """Counts every stop request (also those that found it latched already)."""
        return self._generation

    def latch(self, reason: str) -> bool:
        """Latch (again); True if it was not latched before."""
        with self._lock:
            self._generation += 1
            was = self._latched
            self._latched = True
            if not was:
                self.reason = reason
            return not was

    def release(self, generation: int) -> bool:
        """Release for a request made at ``generation``: refused (False) if a stop came since."""
        with self._lock:
            if generation != self._generation:
                return False
            self._latched = False
            self.reason = ""
            return True


class TokenBucket:
    """``rate`` events per second on average, bursts of up to ``rate`` (time passed in)."""

    def __init__(self, rate: float, now: float) -> None:
        self.rate = rate
        self._tokens = rate
        self._t = now

    def take(self, now: float) -> bool:
        self._tokens = min(self.rate, self._tokens + max(now - self._t, 0.0) * self.rate)
        self._t = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False
