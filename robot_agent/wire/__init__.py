"""The MIRRAX wire protocol (SPEC section 7): ROS 2 CDR messages over Zenoh.

- :mod:`.messages`: the type store (ROS 2 Humble + ``mirrax_msgs``), ``encode`` / ``decode``,
  builders and converters, ``msg_definitions()`` for MCAP schemas.
- :mod:`.keys`: the key table (``TOPICS``), ``key(ns, topic)``, namespace validation.
- :mod:`.session`: ``ZenohOptions``, ``open_session`` (loopback, no scouting, no shared memory)
  and the typed ``Bus``.
"""

from .keys import DEFAULT_NAMESPACE, TOPICS, Direction, Topic, key, validate_namespace
from .messages import WireError, decode, encode, msg_definitions
from .session import Bus, SessionError, ZenohOptions, free_tcp_port, open_session

__all__ = [
    "DEFAULT_NAMESPACE",
    "TOPICS",
    "Bus",
    "Direction",
    "SessionError",
    "Topic",
    "WireError",
    "ZenohOptions",
    "decode",
    "encode",
    "free_tcp_port",
    "key",
    "msg_definitions",
    "open_session",
    "validate_namespace",
]
