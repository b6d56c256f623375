"""The MIRRAX key table (SPEC section 7), as data.

Keys are ``<ns>/<topic>``; the namespace (default ``mirrax``) names one robot. Each topic has
one ROS 2 message type, a direction, and a nominal rate (0 = on demand); a sensor's topic takes
its rate from the sensor in the robot description (:func:`nominal_rate_hz`), so the number is
kept once. ``robot_description`` and ``tf_static`` are latched: the robot answers ``get`` on
them with the latest value (a Zenoh queryable) and publishes it whenever the key gains subscribers
after having none (Zenoh's matching status; ROS 2 calls the pair transient-local durability).

>>> key("mirrax", "odom")
'mirrax/odom'
>>> TOPICS["cmd_vel"].msgtype
'geometry_msgs/msg/Twist'
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from robot_agent.description import RobotDescription

DEFAULT_NAMESPACE = "mirrax"


class Direction(StrEnum):
    ROBOT_TO_OPERATOR = "robot->operator"
    OPERATOR_TO_ROBOT = "operator->robot"


ROBOT = Direction.ROBOT_TO_OPERATOR
OPERATOR = Direction.OPERATOR_TO_ROBOT


@dataclass(frozen=True)
class Topic:
    """One row of the key table."""

    name: str
    msgtype: str
    direction: Direction
    rate_hz: float = 0.0  # nominal rate; 0 = on demand (or latched), or the sensor's rate
    latched: bool = False  # answered by a queryable with the latest value
    note: str = ""
    sensor: str = ""  # the description's [sensors.<name>] whose rate_hz this topic runs at

    @property
    def from_robot(self) -> bool:
        return self.direction is Direction.ROBOT_TO_OPERATOR


_TABLE: tuple[Topic, ...] = (
    Topic("odom", "nav_msgs/msg/Odometry", ROBOT, 50.0),
    Topic(
        "joint_states",
        "sensor_msgs/msg/JointState",
        ROBOT,
        50.0,
        note="wheel_1..4, leg_1, leg_2, arm_lift, pan, tilt",
    ),
    Topic("tf", "tf2_msgs/msg/TFMessage", ROBOT, 50.0, note="odom->base_link and every moving joint of the URDF"),
    Topic("tf_static", "tf2_msgs/msg/TFMessage", ROBOT, 0.0, latched=True, note="every fixed joint of the URDF"),
    Topic("scan_front", "sensor_msgs/msg/LaserScan", ROBOT, sensor="lidar_front"),
    Topic("scan_top", "sensor_msgs/msg/LaserScan", ROBOT, sensor="lidar_top"),
    Topic("gamma", "mirrax_msgs/msg/GammaCounts", ROBOT, sensor="gamma"),
    Topic("status", "mirrax_msgs/msg/RobotStatus", ROBOT, 5.0, note="and at once on every refusal or fault"),
    Topic("robot_description", "std_msgs/msg/String", ROBOT, 0.0, latched=True, note="URDF"),
    Topic("cmd_vel", "geometry_msgs/msg/Twist", OPERATOR, 20.0, note="body frame; 20 Hz while driving"),
    Topic("cmd_legs", "sensor_msgs/msg/JointState", OPERATOR, note="leg_1, leg_2 position targets (rad)"),
    Topic("cmd_arm", "sensor_msgs/msg/JointState", OPERATOR, note="arm_lift, pan, tilt position targets (rad)"),
    Topic("estop", "std_msgs/msg/Bool", OPERATOR, note="true latches the stop; false releases it"),
    Topic("cmd_scan", "mirrax_msgs/msg/ScanCommand", OPERATOR, note="stop-and-scan pan sweep"),
    Topic("cmd_mode", "mirrax_msgs/msg/ModeCommand", OPERATOR, note="pose source, port transit, e-stop reset"),
    Topic("cmd_goal", "geometry_msgs/msg/PoseStamped", OPERATOR, note="floor point to drive to, legs fixed"),
)

TOPICS: dict[str, Topic] = {t.name: t for t in _TABLE}

_FORBIDDEN = set("*$#?")


def validate_namespace(ns: str) -> str:
    """Return ``ns`` if it can prefix a key, else ValueError saying why.

    A namespace is non-empty, has no wildcard or reserved characters (``* $ # ?``), no leading
    or trailing slash, no empty segment (``//``) and no whitespace.
    """
    if not isinstance(ns, str):
        raise ValueError(f"namespace must be a string, not {type(ns).__name__}")
    if not ns:
        raise ValueError("namespace must not be empty")
    bad = sorted(set(ns) & _FORBIDDEN)
    if bad:
        raise ValueError(f"namespace {ns!r} must not contain {' '.join(bad)} (wildcards / reserved in Zenoh keys)")
    if ns.startswith("/") or ns.endswith("/"):
        raise ValueError(f"namespace {ns!r} must not start or end with '/'")
    if "//" in ns:
        raise ValueError(f"namespace {ns!r} must not contain an empty segment '//'")
    if any(c.isspace() for c in ns):
        raise ValueError(f"namespace {ns!r} must not contain whitespace")
    return ns


def topic(name: str) -> Topic:
    """The key table row of ``name``; ValueError naming the known topics otherwise."""
    try:
        return TOPICS[name]
    except KeyError:
        raise ValueError(f"unknown topic {name!r}; known: {', '.join(TOPICS)}") from None


def nominal_rate_hz(topic_name: str, desc: RobotDescription) -> float:
    """The rate ``topic_name`` is published at (Hz; 0 = on demand): the key table's, or for a
    sensor's topic that sensor's ``rate_hz`` in the robot description."""
    t = topic(topic_name)
    return getattr(desc.sensors, t.sensor).rate_hz if t.sensor else t.rate_hz


def key(ns: str, topic_name: str) -> str:
    """The Zenoh key of ``topic_name`` in namespace ``ns`` (both validated)."""
    validate_namespace(ns)
    topic(topic_name)
    return f"{ns}/{topic_name}"


def split_key(k: str) -> tuple[str, str]:
    """Inverse of :func:`key`: ``"a/b/odom"`` -> ``("a/b", "odom")``."""
    ns, sep, name = k.rpartition("/")
    if not sep:
        raise ValueError(f"key {k!r} has no namespace")
    validate_namespace(ns)
    topic(name)
    return ns, name
