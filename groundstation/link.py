"""The station's side of Zenoh: telemetry in, commands out, connection health and notices.

:class:`RobotLink` is transport only: it subscribes to the robot's telemetry, keeps the latest
state (thread-safe; :meth:`RobotLink.snapshot` returns an immutable copy), hands every telemetry
message to its listeners (:meth:`RobotLink.on_telemetry`: the map worker, whoever composes the
station subscribes it), publishes the operator's commands, and turns every command refusal (a
status with a new ``outcome_seq`` whose outcome is refused) and every new fault into a
:class:`Notice` for the browsers.

Latency is measured on odom: its *stamp age* is the station's wall clock minus the odom header
stamp (the agent stamps with its own clock). That is the one-way latency only when both clocks
agree (NTP, or the same machine). The demo's simulated clock starts at the wall time but drops
behind it by every stall it re-anchors after (robot_agent.agent.clock), so the station also keeps
the minimum stamp age over the last 30 s: when that minimum exceeds ``CLOCK_DISAGREES_MS`` (a
delivery faster than it is impossible on a link that is any good), the clocks disagree, and the
latency shown is the stamp age less that minimum, i.e. the delay above the fastest recent
delivery, with the clock offset reported beside it. The connection's age (time since the last
message of any kind, station clock only) needs no clock agreement and decides "connected".
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from robot_agent.description import RobotDescription
from robot_agent.model.tf_tree import MAP_FRAME
from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, WaitCallback, ZenohOptions
from robot_agent.wire.status import StatusReport

log = logging.getLogger("mirrax.station.link")

TELEMETRY = ("odom", "joint_states", "scan_front", "scan_top", "gamma", "status")
CONNECTED_WITHIN_S = 1.0  # the robot counts as connected while its messages are this fresh
CLOCK_DISAGREES_MS = 50.0  # a minimum stamp age above this: the robot's clock is not the station's
LATENCY_WINDOW_S = 30.0

TelemetryListener = Callable[[str, Any, float], None]  # (topic, decoded message, arrival time)
StatusListener = Callable[[StatusReport], None]


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The robot as last heard, and the link's health (station clock)."""

    pose: tuple[float, float, float] | None = None  # x, y, theta in odom
    twist: tuple[float, float, float] = (0.0, 0.0, 0.0)  # body frame
    odom_stamp: float = 0.0
    joints: dict[str, float] = field(default_factory=dict)
    status: StatusReport | None = None
    age_s: float = math.inf  # since the last message of any kind
    latency_ms: float | None = None
    stamp_age_ms: float | None = None  # station wall clock - odom stamp
    clock_offset_ms: float | None = None  # set when the clocks evidently disagree
    rates_hz: dict[str, float] = field(default_factory=dict)

    @property
    def connected(self) -> bool:
        return self.age_s <= CONNECTED_WITHIN_S


@dataclass(frozen=True, slots=True)
class Notice:
    level: str  # "refusal", "fault", "info", "warning"
    title: str
    body: str


class _RateMeter:
    def __init__(self) -> None:
        self.times: deque[float] = deque(maxlen=200)

    def hit(self, t: float) -> None:
        self.times.append(t)

    def rate(self, now: float, window: float = 2.0) -> float:
        # A copy: Zenoh's thread appends while the render thread counts (a deque must not change mid-iteration).
        n = sum(1 for t in tuple(self.times) if now - t <= window)
        return n / window


class RobotLink:
    def __init__(self, options: ZenohOptions, ns: str, desc: RobotDescription) -> None:
        self.options = options
        self.ns = ns
        self.desc = desc
        self.bus: Bus | None = None
        self._lock = threading.Lock()
        self._snap = Snapshot()
        self._last_rx = -math.inf
        self._rates = {t: _RateMeter() for t in TELEMETRY}
        self._notices: deque[Notice] = deque(maxlen=200)
        self._seen_seq: int | None = None
        self._seen_faults: set[str] = set()
        self._status_listeners: list[StatusListener] = []
        self._telemetry_listeners: list[TelemetryListener] = []
        self.robot_urdf: str | None = None
        self.decode_errors = 0
        self._ages: deque[tuple[float, float]] = deque(maxlen=5000)
        self._min_age = math.inf
        self._min_age_at = -math.inf

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self, *, wait_s: float = 0.0, on_wait: WaitCallback | None = None) -> None:
        """Connect (waiting up to ``wait_s`` for the robot, as :func:`open_session` does) and
        subscribe to its telemetry."""
        self.bus = Bus.open(self.options, self.ns, on_error=self._on_error, wait_s=wait_s, on_wait=on_wait)
        m.encode(m.bool_msg(True))  # rosbags builds a type's encoder on first use: not on the first STOP
        for topic in TELEMETRY:
            self.bus.subscribe(topic, getattr(self, f"_on_{topic}"))
        threading.Thread(target=self._fetch_description, name="station-description", daemon=True).start()

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None

    def _fetch_description(self) -> None:
        bus = self.bus
        deadline = time.monotonic() + 30.0
        while bus is not None and not bus.closed and time.monotonic() < deadline:
            try:
                msg = bus.get_latched("robot_description", timeout=2.0)
            except Exception as exc:  # noqa: BLE001 - a bad reply is a notice, not a crash
                self._notice("warning", "robot_description", f"could not read the robot's URDF: {exc}")
                return
            if msg is not None:
                self.robot_urdf = msg.data
                return

    # -- state ----------------------------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        now = time.monotonic()
        with self._lock:
            snap = self._snap
            age = now - self._last_rx
        return replace(snap, age_s=age, rates_hz={t: r.rate(now) for t, r in self._rates.items()})

    def take_notices(self) -> list[Notice]:
        out = []
        while self._notices:
            out.append(self._notices.popleft())
        return out

    def on_status(self, listener: StatusListener) -> None:
        """Call ``listener(StatusReport)`` on every status (in Zenoh's thread: keep it short)."""
        self._status_listeners.append(listener)

    def on_telemetry(self, listener: TelemetryListener) -> None:
        """Call ``listener(topic, msg, arrived)`` on every telemetry message, decoded, with its
        arrival time (station monotonic clock), in Zenoh's thread: keep it short. Register before
        :meth:`start` to miss nothing."""
        self._telemetry_listeners.append(listener)

    @staticmethod
    def _tell(listeners: list, *args: Any) -> None:
        for listener in list(listeners):
            try:
                listener(*args)
            except Exception:  # noqa: BLE001 - a listener's fault is not the link's
                log.exception("listener %r failed", listener)

    def _notice(self, level: str, title: str, body: str) -> None:
        log.info("%s: %s", title, body) if level in ("info", "refusal") else log.warning("%s: %s", title, body)
        self._notices.append(Notice(level, title, body))

    def _touch(self, topic: str, msg: Any) -> None:
        """Count the message's arrival and hand it to the telemetry listeners."""
        now = time.monotonic()
        self._last_rx = now
        self._rates[topic].hit(now)
        self._tell(self._telemetry_listeners, topic, msg, now)

    def _on_error(self, topic: str, exc: Exception) -> None:
        self.decode_errors += 1
        log.warning("%s: %s", topic, exc)

    # -- telemetry callbacks (Zenoh's threads) ----------------------------------------------------

    def _on_odom(self, msg: Any, _raw: bytes) -> None:
        self._touch("odom", msg)
        stamp = m.header_stamp_s(msg)
        x, y, th = m.odometry_to_pose2d(msg)
        twist = m.odometry_to_twist(msg)
        age = (time.time() - stamp) * 1e3
        now = time.monotonic()
        with self._lock:
            ages = self._ages
            ages.append((now, age))
            while ages and now - ages[0][0] > LATENCY_WINDOW_S:
                ages.popleft()
            if now - self._min_age_at > 1.0:  # the window's minimum, refreshed once a second
                self._min_age = min(a for _, a in ages)
                self._min_age_at = now
            floor = min(self._min_age, age)
            offset = floor if floor > CLOCK_DISAGREES_MS else None
            latency = age - offset if offset is not None else age
            self._snap = replace(self._snap, pose=(x, y, th), twist=twist, odom_stamp=stamp, latency_ms=latency,
                                 stamp_age_ms=age, clock_offset_ms=offset)

    def _on_joint_states(self, msg: Any, _raw: bytes) -> None:
        self._touch("joint_states", msg)
        positions = m.joint_positions(msg)
        with self._lock:
            self._snap = replace(self._snap, joints=positions)

    def _on_scan_front(self, msg: Any, _raw: bytes) -> None:
        self._touch("scan_front", msg)

    def _on_scan_top(self, msg: Any, _raw: bytes) -> None:
        self._touch("scan_top", msg)

    def _on_gamma(self, msg: Any, _raw: bytes) -> None:
        self._touch("gamma", msg)

    def _on_status(self, msg: Any, _raw: bytes) -> None:
        self._touch("status", msg)
        view = StatusReport.from_msg(msg)
        with self._lock:
            self._snap = replace(self._snap, status=view)
        if self._seen_seq is None:
            self._seen_seq = view.outcome_seq  # what happened before we joined is history
        elif view.outcome_seq != self._seen_seq:
            self._seen_seq = view.outcome_seq
            if view.last_outcome.startswith("refused"):
                self._notice("refusal", f"{view.last_command} refused", view.last_outcome)
        faults = set(view.faults)
        for fault in sorted(faults - self._seen_faults):
            self._notice("fault", "Robot fault", fault)
        self._seen_faults = faults
        self._tell(self._status_listeners, view)

    # -- commands -------------------------------------------------------------------------------

    def _publish(self, topic: str, msg: Any, *, wait: bool = False) -> bool:
        bus = self.bus
        if bus is None:
            return False
        if wait:
            bus.wait_matched(topic, timeout=0.5)
        bus.publish(topic, msg)
        return True

    def send_twist(self, twist: tuple[float, float, float]) -> None:
        self._publish("cmd_vel", m.twist(*twist))

    def send_legs(self, phi1: float, phi2: float) -> None:
        self._publish("cmd_legs", m.joint_state(("leg_1", "leg_2"), (phi1, phi2), stamp_s=time.time()), wait=True)

    def send_arm(self, **targets: float) -> None:
        names = tuple(targets)
        self._publish("cmd_arm", m.joint_state(names, [targets[n] for n in names], stamp_s=time.time()), wait=True)

    def send_estop(self, latched: bool) -> None:
        self._publish("estop", m.bool_msg(latched), wait=True)

    def send_mode(self, *, port_transit: int = -1, reset: bool = False, pose_source: str = "",
                  cancel: bool = False, assist: str = "") -> None:
        self._publish("cmd_mode", m.mode_command(pose_source, port_transit, reset, cancel, assist=assist), wait=True)

    def send_scan(self, pan_from: float, pan_to: float, rate: float) -> None:
        self._publish("cmd_scan", m.scan_command(pan_from, pan_to, rate), wait=True)

    def send_goal(self, x: float, y: float, yaw: float) -> None:
        self._publish("cmd_goal", m.pose_stamped(time.time(), MAP_FRAME, x, y, 0.0, yaw), wait=True)
