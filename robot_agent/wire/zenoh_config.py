"""Zenoh sessions that stay on loopback: the options, the config built from them, and opening it.

Defaults (SPEC section 7): the agent listens on ``tcp/127.0.0.1:7447`` and the ground station
and tools connect there; multicast and gossip scouting are off; shared memory is off (it leaves
files in /dev/shm). Nothing listens on anything but 127.0.0.1 unless endpoints are passed.

How the Zenoh config is built by :func:`open_session`, key by key, first match wins:

============================== ==================================================================
key                            value
============================== ==================================================================
``mode``                       the option if passed explicitly; else the file's if it sets one;
                               else the option's default (``client`` for tools, unless they
                               listen; ``peer`` for the agent)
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
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, field_validator, model_validator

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

    # Tools are clients: the robot's peer routes between its clients, so a second station, a
    # recorder and a bridge hear each other's commands (two peers of the robot do not, with
    # scouting off). The agent is a peer: it listens, and its clients need no router.
    mode: Literal["peer", "client"] = "client"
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
        """The robot agent's options: a peer listening on tcp/127.0.0.1:7447, connecting nowhere."""
        return cls._with_defaults({"mode": "peer", "listen": [DEFAULT_ENDPOINT], "connect": []}, explicit)

    @classmethod
    def tool(cls, **explicit: Any) -> ZenohOptions:
        """A ground station's or tool's options: a client of tcp/127.0.0.1:7447, listening nowhere."""
        mode = "peer" if explicit.get("listen") else "client"  # a tool told to listen is a peer
        return cls._with_defaults({"mode": mode, "listen": [], "connect": [DEFAULT_ENDPOINT]}, explicit)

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


WaitCallback = Callable[[str], None]
WAIT_REPORT_S = 5.0  # how often a waiting tool says what it waits for
RETRY_S = 0.25


def open_session(
    options: ZenohOptions | None = None, *, wait_s: float = 0.0, on_wait: WaitCallback | None = None
) -> zenoh.Session:
    """Open a Zenoh session for ``options`` (default: a tool's, connecting to the local agent).

    A peer whose connect endpoint is not up yet opens anyway and keeps retrying. A client
    (every tool's default: see :class:`ZenohOptions`) cannot open before it reaches the robot:
    it retries for up to ``wait_s`` seconds (``math.inf``: until it does), telling ``on_wait``
    at once and then every few seconds what it waits for. Once open, a client reconnects by
    itself when the robot comes back. Errors are :class:`SessionError` with Zenoh's reason.
    """
    options = options if options is not None else ZenohOptions()
    config = build_config(options)
    mode = _get(config, "mode")
    connect = _get(config, "connect/endpoints")
    if mode == "client" and not connect:
        raise SessionError("a zenoh client needs at least one connect endpoint (scouting is off)")
    deadline = time.monotonic() + wait_s
    next_report = time.monotonic()
    while True:
        try:
            return zenoh.open(build_config(options))  # a config is consumed by zenoh.open
        except zenoh.ZError as exc:
            reason = _zenoh_message(exc)
            now = time.monotonic()
            if mode != "client" or "Unable to connect" not in reason or now >= deadline:
                raise SessionError(
                    f"cannot open zenoh session (mode {mode}, listen {_get(config, 'listen/endpoints')}, "
                    f"connect {connect}): {reason}"
                ) from None
            if on_wait is not None and now >= next_report:
                on_wait(f"waiting for the robot at {', '.join(connect)} ({reason})")
                next_report = now + WAIT_REPORT_S
            time.sleep(min(RETRY_S, max(0.0, deadline - now)))


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
