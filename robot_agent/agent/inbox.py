"""How commands reach the loop: the inbox, the e-stop latch, bounded mailboxes, rate-limited replies.

Commands arrive in Zenoh's threads while the loop runs at 100 Hz; a flood of them (garbage or
not) must neither stall the loop nor delay a stop:

- :class:`CommandInbox`: every command topic's mailboxes, in process and over the wire, taken by
  the loop in a fixed order and at most a budget per tick.
- :class:`EstopLatch`: an e-stop (or an estop payload that cannot be read) latches here, in the
  arriving thread, and the agent stops the wheels from that thread at once. Only the loop
  releases it, and only for a release that arrived after the newest stop (``generation``).
- :class:`LocalMailbox`: the newest few commands of one topic, oldest dropped when full (the
  in-process twin of :class:`robot_agent.wire.session.Mailbox`, which Zenoh itself bounds).
- :class:`TokenBucket`: at most so many immediate status replies per second.

Threading and bookkeeping: no I/O of its own (the inbox subscribes through the bus it is given).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from robot_agent.wire import messages as m
from robot_agent.wire.keys import TOPICS
from robot_agent.wire.session import Bus, Mailbox, Received, decode_sample

# Commands in the order a tick applies them. estop and cmd_mode (which can release a stop) are
# received by callback, to stamp each with the e-stop generation it arrived in; the rest wait in
# Zenoh's own rings. cmd_vel keeps only the newest twist: older ones are dropped, not refused.
COMMAND_TOPICS = ("estop", "cmd_mode", "cmd_vel", "cmd_legs", "cmd_arm", "cmd_scan", "cmd_goal")
CALLBACK_TOPICS = ("estop", "cmd_mode")
MAILBOX_CAPACITY = {"cmd_vel": 1}
DEFAULT_MAILBOX_CAPACITY = 8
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


class CommandInbox:
    """The commands waiting for the loop, in process (:meth:`submit`) and over the wire
    (:meth:`connect`). A stop skips the queue: true on ``estop``, or an estop payload that cannot
    be read, latches ``latch`` in the arriving thread and calls ``on_latched`` there."""

    def __init__(self, latch: EstopLatch, on_latched: Callable[[], None]) -> None:
        self.latch = latch
        self._on_latched = on_latched
        self._local = {t: LocalMailbox(_capacity(t)) for t in COMMAND_TOPICS}
        self._remote: dict[str, Mailbox] = {}
        self._subscriptions: list[Any] = []

    def connect(self, wire: Bus) -> None:
        """Subscribe to every command key."""
        # rosbags builds a type's decoder on first use (milliseconds): not on the first stop
        decode_sample(TOPICS["estop"], m.encode(m.bool_msg(True)), None)
        for topic in COMMAND_TOPICS:
            if topic in CALLBACK_TOPICS:
                sub = wire.subscribe_raw(topic, lambda raw, enc, topic=topic: self.arrived(topic, raw, enc))
            else:
                sub = self._remote[topic] = wire.mailbox(topic, _capacity(topic))
            self._subscriptions.append(sub)

    def close(self) -> None:
        for sub in self._subscriptions:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing down; the session may already be gone
                pass
        self._subscriptions.clear()

    def submit(self, topic: str, msg: Any) -> None:
        """Deliver a command as if it had arrived over the wire."""
        if topic == "estop":
            self._on_estop(msg, None)
        else:
            self._local[topic].put(Arrival(msg, None, self.latch.generation))

    def arrived(self, topic: str, raw: bytes, encoding: Any) -> None:
        """A callback topic's payload, in Zenoh's thread: kept cheap (a flood runs through here)."""
        try:
            msg, error = decode_sample(TOPICS[topic], raw, encoding), None
        except Exception as exc:  # noqa: BLE001 - reported as the command's outcome
            msg, error = None, exc
        if topic == "estop":
            self._on_estop(msg, error)
        else:
            self._local[topic].put(Arrival(msg, error, self.latch.generation))

    def _on_estop(self, msg: Any, error: Exception | None) -> None:
        """True or unreadable latches the stop now; false is a release request, which the loop decides."""
        if error is None and not msg.data:
            self._local["estop"].put(Arrival(msg, None, self.latch.generation))
            return
        if error is None:
            reason = "estop"
        else:
            reason = f"unreadable estop payload ({clip(str(error), 120)}) taken as a stop"
        if self.latch.latch(reason):
            self._on_latched()

    def take(self, budget: int) -> Iterator[tuple[str, Received, int]]:
        """(topic, command, e-stop generation it arrived in), at most ``budget`` of them, topic by
        topic in COMMAND_TOPICS order, each topic's in process first."""
        for topic in COMMAND_TOPICS:
            for source in (self._local[topic], self._remote.get(topic)):
                if source is None or budget <= 0:
                    continue
                for item in source.take(budget):
                    budget -= 1
                    # Zenoh's rings carry no release commands: their e-stop generation is moot.
                    yield topic, item, item.generation if isinstance(item, Arrival) else self.latch.generation


def _capacity(topic: str) -> int:
    return MAILBOX_CAPACITY.get(topic, DEFAULT_MAILBOX_CAPACITY)
