"""Zenoh sessions that stay on loopback, and a typed bus over the MIRRAX key table.

Defaults (SPEC section 7): the agent listens on ``tcp/127.0.0.1:7447`` and the ground station
and tools connect there; multicast and gossip scouting are off; shared memory is off (it leaves
files in /dev/shm). Nothing listens on anything but 127.0.0.1 unless endpoints are passed.

How the Zenoh config is built by :func:`open_session`, key by key, first match wins:

============================== ==================================================================
key                            value
============================== ==================================================================
``mode``                       the option if passed explicitly; else the file's if it sets one;
                               else the option's default (``peer``)
``listen/endpoints``           the option if passed explicitly; else the file's if it differs from
                               Zenoh's built-in default (``tcp/[::]:0`` for peers: all
                               interfaces, which we never leave in place); else the option's
                               default (``[]`` for tools, ``[tcp/127.0.0.1:7447]`` for the agent)
``connect/endpoints``          the option if passed explicitly; else the file's if non-empty;
                               else the option's default (``[tcp/127.0.0.1:7447]`` for tools,
                               ``[]`` for the agent)
``scouting/multicast/enabled`` the file's if it sets it; else ``false``
``scouting/gossip/enabled``    the file's if it sets it; else ``false``
``transport/shared_memory/``   the file's if it sets ``false``; else ``false``. Zenoh's own
``enabled``                    default is ``true``, and a file's ``true`` cannot be told apart
                               from it, so a file cannot turn shared memory on here.
============================== ==================================================================

"Passed explicitly" means given to the :class:`ZenohOptions` constructor (pydantic's
``model_fields_set``); the :meth:`ZenohOptions.agent` / :meth:`ZenohOptions.tool` factories set
role defaults that a file still overrides. A file's "sets it" is read from the loaded config:
Zenoh reports an unset optional key as ``null``. Every other key of the file is used as written.
"""

from __future__ import annotations

import json
import logging
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, field_validator, model_validator

from .keys import DEFAULT_NAMESPACE, TOPICS, Direction, Topic, validate_namespace
from .keys import topic as lookup_topic
from .messages import WireError, decode, encode, msgtype_of

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "unixsock-stream")
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic")
_HOST_PORT = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>[0-9]{1,5})$")


class SessionError(RuntimeError):
    """A Zenoh session that cannot be configured or opened; the message says which and why."""


def validate_endpoint(endpoint: str, *, listening: bool) -> str:
    """Return ``endpoint`` if it is ``<proto>/<address>[?config][#metadata]`` with a known proto.

    IP protocols need ``host:port`` (IPv6 in brackets); port 0 (any free port) only to listen.
    """
    if not isinstance(endpoint, str) or not endpoint:
        raise ValueError("endpoint must be a non-empty string")
    if any(c.isspace() for c in endpoint):
        raise ValueError(f"endpoint {endpoint!r} must not contain whitespace")
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ENDPOINT_PROTOCOLS:
        raise ValueError(
            f"endpoint {endpoint!r} must start with one of {', '.join(p + '/' for p in ENDPOINT_PROTOCOLS)}"
        )
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not address:
        raise ValueError(f"endpoint {endpoint!r} has no address after {proto}/")
    if proto in _IP_PROTOCOLS:
        m = _HOST_PORT.match(address)
        if not m:
            raise ValueError(f"endpoint {endpoint!r}: address must be host:port (IPv6 as [addr]:port)")
        port = int(m["port"])
        if port > 65535 or (port == 0 and not listening):
            raise ValueError(f"endpoint {endpoint!r}: port {port} is out of range")
    return endpoint


class ZenohOptions(BaseModel):
    """How to reach the bus. ``ZenohOptions()`` is a tool's (connect to the local agent);
    :meth:`agent` is the agent's (listen on loopback)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = []
    connect: list[str] = [DEFAULT_ENDPOINT]
    config_file: Path | None = None

    @field_validator("listen")
    @classmethod
    def _listen_endpoints(cls, value: list[str]) -> list[str]:
        return [validate_endpoint(e, listening=True) for e in value]

    @field_validator("connect")
    @classmethod
    def _connect_endpoints(cls, value: list[str]) -> list[str]:
        return [validate_endpoint(e, listening=False) for e in value]

    @model_validator(mode="after")
    def _client_does_not_listen(self) -> ZenohOptions:
        if self.mode == "client" and self.listen:
            raise ValueError("a client does not listen: give connect endpoints only (or use mode peer)")
        return self

    @classmethod
    def agent(cls, **explicit: Any) -> ZenohOptions:
        """The robot agent's options: listen on tcp/127.0.0.1:7447, connect nowhere."""
        return cls._with_defaults({"listen": [DEFAULT_ENDPOINT], "connect": []}, explicit)

    @classmethod
    def tool(cls, **explicit: Any) -> ZenohOptions:
        """A ground station's or tool's options: connect to tcp/127.0.0.1:7447, listen nowhere."""
        return cls._with_defaults({"listen": [], "connect": [DEFAULT_ENDPOINT]}, explicit)

    @classmethod
    def _with_defaults(cls, defaults: dict[str, Any], explicit: dict[str, Any]) -> ZenohOptions:
        checked = cls(**{**defaults, **explicit})  # validates everything
        return cls.model_construct(_fields_set=set(explicit), **dict(checked))


def _zenoh_message(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return re.sub(r" at /[^\s\]]+:\d+\.?", "", text).strip()  # drop zenoh's source locations


def _get(config: zenoh.Config, key: str) -> Any:
    return json.loads(config.get_json(key))


def _put(config: zenoh.Config, key: str, value: Any) -> None:
    config.insert_json5(key, json.dumps(value))


def build_config(options: ZenohOptions) -> zenoh.Config:
    """The Zenoh config for ``options`` (see the module docstring for the precedence)."""
    explicit = options.model_fields_set
    if options.config_file is not None:
        try:
            config = zenoh.Config.from_file(str(options.config_file))
        except zenoh.ZError as exc:
            raise SessionError(f"{options.config_file}: cannot load zenoh config: {_zenoh_message(exc)}") from None
    else:
        config = zenoh.Config()
    pristine = zenoh.Config()

    def file_sets(key: str) -> bool:
        return options.config_file is not None and _get(config, key) != _get(pristine, key)

    if "mode" in explicit or _get(config, "mode") is None:
        _put(config, "mode", options.mode)
    if "listen" in explicit or not file_sets("listen/endpoints"):
        _put(config, "listen/endpoints", list(options.listen))
    if "connect" in explicit or not file_sets("connect/endpoints"):
        _put(config, "connect/endpoints", list(options.connect))
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if _get(config, key) is None:
            _put(config, key, False)
    _put(config, "transport/shared_memory/enabled", False)
    return config


def effective_endpoints(options: ZenohOptions) -> tuple[list[str], list[str]]:
    """(listen, connect) endpoints a session of ``options`` uses: a config file's, where it sets
    them, else ours (for start-up lines that say where the robot really is)."""
    config = build_config(options)
    return list(_get(config, "listen/endpoints") or []), list(_get(config, "connect/endpoints") or [])


def open_session(options: ZenohOptions | None = None) -> zenoh.Session:
    """Open a Zenoh session for ``options`` (default: a tool's, connecting to the local agent).

    A peer whose connect endpoint is not up yet opens anyway and keeps retrying; a client
    fails at once. Errors are :class:`SessionError` with Zenoh's reason.
    """
    options = options if options is not None else ZenohOptions()
    config = build_config(options)
    mode = _get(config, "mode")
    if mode == "client" and not _get(config, "connect/endpoints"):
        raise SessionError("a zenoh client needs at least one connect endpoint (scouting is off)")
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise SessionError(
            f"cannot open zenoh session (mode {mode}, listen {_get(config, 'listen/endpoints')}, "
            f"connect {_get(config, 'connect/endpoints')}): {_zenoh_message(exc)}"
        ) from None


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    ) -> Bus:
        """Open a session for ``options`` and a bus that closes it on :meth:`close`."""
        validate_namespace(namespace)
        return cls(open_session(options), namespace, on_error=on_error, owns_session=True)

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
