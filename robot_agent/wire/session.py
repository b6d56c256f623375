"""A typed bus over the MIRRAX key table (SPEC section 7), on a Zenoh session from
:mod:`.zenoh_config` (whose names are re-exported here: most callers want both)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from .keys import DEFAULT_NAMESPACE, TOPICS, Direction, Topic, validate_namespace
from .keys import topic as lookup_topic
from .messages import WireError, decode, encode, msgtype_of
from .zenoh_config import (
    DEFAULT_ENDPOINT,
    DEFAULT_PORT,
    SessionError,
    WaitCallback,
    ZenohOptions,
    build_config,
    effective_endpoints,
    free_tcp_port,
    open_session,
    validate_endpoint,
)

__all__ = [
    "DEFAULT_ENDPOINT", "DEFAULT_PORT", "Bus", "Latched", "Mailbox", "Received", "SessionError",
    "Subscription", "WaitCallback", "ZenohOptions", "build_config", "decode_sample", "effective_endpoints",
    "free_tcp_port", "open_session", "validate_endpoint",
]

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# The typed bus

ErrorCallback = Callable[[str, Exception], None]
MessageCallback = Callable[[Any, bytes], None]


def _log_error(topic: str, error: Exception) -> None:
    log.warning("%s: %s", topic, error)


def _qos(t: Topic) -> dict[str, Any]:
    # Robot data must never stall the robot's loop: drop under congestion. Operator commands are
    # few and matter: block rather than drop. The e-stop goes first.
    if t.name == "estop":
        return {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "priority": zenoh.Priority.REAL_TIME,
            "express": True,
        }
    if t.direction is Direction.OPERATOR_TO_ROBOT:
        return {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.INTERACTIVE_HIGH}
    return {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA}


def _encoding(msgtype: str) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_CDR.with_schema(msgtype)


def _check_encoding(encoding: Any, t: Topic) -> None:
    """A sender that declares another type (application/cdr;<type>) is refused before decoding;
    payloads without a schema (e.g. from a DDS bridge) are decoded as the key's type."""
    text = str(encoding) if encoding is not None else ""
    base, sep, schema = text.partition(";")
    if sep and base == "application/cdr" and schema and schema != t.msgtype:
        raise WireError(f"{t.msgtype}: payload on '{t.name}' declared as {schema}")


class _Subscribed:
    """A Zenoh subscriber held for one topic; :meth:`undeclare` stops it (also done by
    :meth:`Bus.close`)."""

    def __init__(self, topic: Topic) -> None:
        self.topic = topic
        self._subscriber: Any = None

    def undeclare(self) -> None:
        if self._subscriber is not None:
            try:
                self._subscriber.undeclare()
            except zenoh.ZError:
                pass  # session already closed
            self._subscriber = None


class Subscription(_Subscribed):
    """A live subscription delivering to a callback."""

    def __init__(self, topic: Topic, on_error: ErrorCallback) -> None:
        super().__init__(topic)
        self.on_error = on_error
        self.received = 0
        self.errors = 0


@dataclass(frozen=True, slots=True)
class Received:
    """One payload taken from a :class:`Mailbox`: the message, or why it could not be decoded."""

    msg: Any
    error: Exception | None = None


class Mailbox(_Subscribed):
    """The newest ``capacity`` payloads of one topic, held by Zenoh itself (a ring that drops the
    oldest), decoded only when taken. A flood costs the receiving process no Python work per
    message: only what :meth:`take` is asked for is ever decoded."""

    def __init__(self, bus: Bus, topic: Topic, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"mailbox capacity must be at least 1, got {capacity}")
        super().__init__(topic)
        self.capacity = capacity
        self._subscriber = bus.session.declare_subscriber(bus.key(topic.name), zenoh.handlers.RingChannel(capacity))

    def take(self, limit: int) -> list[Received]:
        """Up to ``limit`` payloads, oldest first."""
        out: list[Received] = []
        sub = self._subscriber
        while sub is not None and len(out) < limit:
            sample = sub.try_recv()
            if sample is None:
                break
            try:
                out.append(Received(decode_sample(self.topic, sample.payload.to_bytes(), sample.encoding)))
            except WireError as exc:
                out.append(Received(None, exc))
        return out


def decode_sample(t: Topic, payload: bytes, encoding: Any) -> Any:
    """The message in ``payload`` on topic ``t``; :class:`WireError` (one line) if it is not one."""
    try:
        _check_encoding(encoding, t)
        return decode(payload, t.msgtype)
    except WireError:
        raise
    except Exception as exc:
        raise WireError(f"{t.msgtype}: {exc}") from None


class Latched:
    """The latest value of a latched topic, answered to every ``get`` on its key and published
    whenever the key gains subscribers after having none (Zenoh's matching status changes only
    then: a subscriber that joins others already listening gets the value by ``get``)."""

    def __init__(self, bus: Bus, topic: Topic, msg: Any) -> None:
        self._bus = bus
        self.topic = topic
        self._lock = threading.Lock()
        self._payload = b""
        self._set(msg)
        self._queryable: Any = None
        self._matching: Any = None

    def _set(self, msg: Any) -> bytes:
        payload = self._bus._encode_for(self.topic, msg)
        with self._lock:
            self._payload = payload
        return payload

    def update(self, msg: Any) -> None:
        """Replace the value (answered from now on) and publish it to live subscribers."""
        payload = self._set(msg)
        self._bus._put(self.topic, payload)

    def _answer(self, query: Any) -> None:
        try:
            with self._lock:
                payload = self._payload
            query.reply(self._bus.key(self.topic.name), payload, encoding=_encoding(self.topic.msgtype))
        except Exception as exc:  # never raise in zenoh's thread
            self._bus._report(self.topic.name, exc, None)

    def _on_matching(self, status: Any) -> None:
        if not status.matching or self._bus.closed:
            return
        try:
            with self._lock:
                payload = self._payload
            self._bus._put(self.topic, payload)
        except Exception as exc:  # never raise in zenoh's thread
            self._bus._report(self.topic.name, exc, None)

    def undeclare(self) -> None:
        for entity in (self._matching, self._queryable):
            if entity is not None:
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
        self._matching = self._queryable = None


class Bus:
    """Typed publish / subscribe / latched values over one session and namespace.

    Topics are the names of the key table (``"odom"``, ``"cmd_vel"``...); a message of another
    type than the topic's is refused with :class:`~robot_agent.wire.messages.WireError` (a
    ValueError). Subscriber callbacks run in Zenoh's threads: they get ``(msg, raw_bytes)``;
    a payload that does not decode, or a callback that raises, goes to ``on_error(topic, exc)``
    (default: a logged warning) and never back into Zenoh.
    """

    def __init__(
        self,
        session: zenoh.Session,
        namespace: str = DEFAULT_NAMESPACE,
        *,
        on_error: ErrorCallback | None = None,
        owns_session: bool = False,
    ) -> None:
        self.namespace = validate_namespace(namespace)
        self.session = session
        self.on_error = on_error or _log_error
        self._owns_session = owns_session
        self._publishers: dict[str, Any] = {}
        self._subscriptions: list[_Subscribed] = []
        self._latched: dict[str, Latched] = {}
        self._lock = threading.Lock()
        self._closed = False

    @classmethod
    def open(
        cls,
        options: ZenohOptions | None = None,
        namespace: str = DEFAULT_NAMESPACE,
        *,
        on_error: ErrorCallback | None = None,
        wait_s: float = 0.0,
        on_wait: WaitCallback | None = None,
    ) -> Bus:
        """Open a session for ``options`` (waiting as :func:`open_session` does) and a bus that
        closes it on :meth:`close`."""
        validate_namespace(namespace)
        session = open_session(options, wait_s=wait_s, on_wait=on_wait)
        return cls(session, namespace, on_error=on_error, owns_session=True)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def key(self, topic: str) -> str:
        lookup_topic(topic)
        return f"{self.namespace}/{topic}"

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._closed

    # -- internals ------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise WireError("bus is closed")

    def _encode_for(self, t: Topic, msg: Any) -> bytes:
        got = msgtype_of(msg)
        if got != t.msgtype:
            raise WireError(f"topic '{t.name}' carries {t.msgtype}, not {got}")
        return encode(msg)

    def _publisher(self, t: Topic) -> Any:
        self._check_open()
        with self._lock:
            pub = self._publishers.get(t.name)
            if pub is None:
                pub = self.session.declare_publisher(self.key(t.name), encoding=_encoding(t.msgtype), **_qos(t))
                self._publishers[t.name] = pub
        return pub

    def _put(self, t: Topic, payload: bytes) -> None:
        self._publisher(t).put(payload)

    def _report(self, topic: str, error: Exception, sub: Subscription | None) -> None:
        handler = self.on_error
        if sub is not None:
            sub.errors += 1
            handler = sub.on_error
        try:
            handler(topic, error)
        except Exception:  # an error handler that raises must not reach zenoh either
            log.exception("%s: on_error callback raised", topic)

    # -- API ------------------------------------------------------------------------------------

    def publish(self, topic: str, msg: Any) -> None:
        """Publish ``msg`` on ``topic`` (a latched topic declared here also updates its value)."""
        t = lookup_topic(topic)
        latched = self._latched.get(topic)
        if latched is not None:
            latched.update(msg)
        else:
            self._put(t, self._encode_for(t, msg))

    def wait_matched(self, topic: str, timeout: float = 2.0) -> bool:
        """Wait until some subscriber of ``topic`` is known to this session (True), or the timeout
        passes (False). A tool that publishes once right after opening its session should wait:
        Zenoh drops a put that no known subscriber matches."""
        pub = self._publisher(lookup_topic(topic))
        deadline = time.monotonic() + timeout
        # matching_status is a MatchingStatus object (always truthy), despite the stub's "bool".
        while not pub.matching_status.matching:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def subscribe(
        self,
        topic: str,
        callback: MessageCallback,
        *,
        on_error: ErrorCallback | None = None,
    ) -> Subscription:
        """Call ``callback(msg, raw_bytes)`` for each message on ``topic``, in Zenoh's thread."""
        t = lookup_topic(topic)
        return self.subscribe_raw(topic, lambda raw, encoding: callback(decode_sample(t, raw, encoding), raw),
                                  on_error=on_error)

    def subscribe_raw(
        self,
        topic: str,
        callback: Callable[[bytes, Any], None],
        *,
        on_error: ErrorCallback | None = None,
    ) -> Subscription:
        """Call ``callback(payload, encoding)`` for each sample on ``topic`` in Zenoh's thread,
        undecoded (see :func:`decode_sample`): for a receiver that must act on every arrival but
        decode later, or more cheaply. ``received`` counts the samples the callback took without
        raising; what it raised goes to ``on_error``."""
        self._check_open()
        t = lookup_topic(topic)
        sub = Subscription(t, on_error or self.on_error)

        def handle(sample: Any) -> None:
            try:
                callback(sample.payload.to_bytes(), sample.encoding)
            except Exception as exc:  # a bad payload (WireError) or the callback's own failure
                self._report(topic, exc, sub)
                return
            sub.received += 1

        sub._subscriber = self.session.declare_subscriber(self.key(topic), handle)
        with self._lock:
            self._subscriptions.append(sub)
        return sub

    def mailbox(self, topic: str, capacity: int) -> Mailbox:
        """A :class:`Mailbox` holding the newest ``capacity`` payloads of ``topic``."""
        self._check_open()
        box = Mailbox(self, lookup_topic(topic), capacity)
        with self._lock:
            self._subscriptions.append(box)
        return box

    def declare_latched(self, topic: str, msg: Any) -> Latched:
        """Answer every ``get`` on ``topic`` with the latest value (first ``msg``) and publish it
        when subscribers appear (:class:`Latched`); publishing on the topic through this bus, or
        :meth:`Latched.update`, replaces it."""
        self._check_open()
        t = lookup_topic(topic)
        if not t.latched:
            names = ", ".join(x.name for x in TOPICS.values() if x.latched)
            raise WireError(f"topic '{topic}' is not latched (latched: {names})")
        if topic in self._latched:
            raise WireError(f"topic '{topic}' is already declared latched on this bus")
        latched = Latched(self, t, msg)
        latched._queryable = self.session.declare_queryable(self.key(topic), latched._answer, complete=True)
        with self._lock:
            self._latched[topic] = latched
        # zenoh reports the current status at once: published now if someone already listens
        latched._matching = self._publisher(t).declare_matching_listener(latched._on_matching)
        return latched

    def get_latched(self, topic: str, timeout: float = 2.0) -> Any | None:
        """The latched value of ``topic``, or None if nobody answers within ``timeout`` seconds.

        Keeps asking until the deadline (a session that has just connected may not have heard
        of the queryable yet). A reply that does not decode raises WireError.
        """
        self._check_open()
        t = lookup_topic(topic)
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            replies = self.session.get(self.key(topic), timeout=max(remaining, 0.01))
            for reply in replies:
                sample = reply.ok
                if sample is None:
                    continue
                _check_encoding(sample.encoding, t)
                return decode(sample.payload.to_bytes(), t.msgtype)
            time.sleep(min(0.05, max(deadline - time.monotonic(), 0)))

    def close(self) -> None:
        """Undeclare everything this bus declared; close the session if the bus opened it."""
        if self._closed:
            return
        self._closed = True
        with self._lock:
            subs, self._subscriptions = self._subscriptions, []
            latched, self._latched = self._latched, {}
            pubs, self._publishers = self._publishers, {}
        for s in subs:
            s.undeclare()
        for lt in latched.values():
            lt.undeclare()
        for p in pubs.values():
            try:
                p.undeclare()
            except zenoh.ZError:
                pass
        if self._owns_session:
            self.session.close()
