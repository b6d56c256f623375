"""The parts of the agent's status (mirrax_msgs/RobotStatus, robot_agent.wire.status) that need
keeping between ticks: recent fault events, the geometry figures of the legs' configuration, the
loop's own rate and lateness, and the last stamp sent on each topic. Pure bookkeeping: no I/O.

Units: s (loop time), Hz, ms for lateness; m for margins and widths; rad for leg angles.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model import geometry
from robot_agent.model.controllability import gsi_by_set
from robot_agent.model.kinematics import KinematicParams
from robot_agent.sensors import Reading
from robot_agent.servos.bus import ServoState
from robot_agent.wire.status import ServoReport

# A fault event (collision, refused goals) stays in status faults this long (s).
FAULT_SHOWN_S = 5.0
FAULTS_KEPT = 20
# Status geometry (GSI, footprint, margin) is recomputed when a leg moved this much (rad).
GEOMETRY_REFRESH = math.radians(0.5)
# A stamp no later than its topic's last is moved this far past it (s): 1 us is several float64
# steps at epoch times (2.4e-7 s), so it survives the nanosecond header stamp.
STAMP_STEP_S = 1e-6


class TopicStamps:
    """Header stamps strictly increasing per topic, on the agent's one clock (the rule:
    robot_agent.agent.telemetry's module doc)."""

    def __init__(self) -> None:
        self._last: dict[str, float] = {}

    def next(self, topic: str, t: float) -> float:
        """``t``, or STAMP_STEP_S past the last stamp of ``topic`` if ``t`` is not later than that
        (a non-finite ``t`` is passed on: the message refuses it)."""
        last = self._last.get(topic)
        if last is not None and t < last + STAMP_STEP_S:
            t = last + STAMP_STEP_S
        if math.isfinite(t):
            self._last[topic] = t
        return t

    def restamp(self, topic: str, reading: Reading) -> Reading:
        """The reading, with its stamp moved on as :meth:`next` says (the same object if it need not)."""
        t = self.next(topic, reading.stamp)
        return reading if t == reading.stamp else dataclasses.replace(reading, stamp=t)


class FaultEvents:
    """Fault events as they happen; status shows each for :data:`FAULT_SHOWN_S`."""

    def __init__(self) -> None:
        self.events: list[tuple[float, str]] = []  # (time, text), the newest FAULTS_KEPT

    def note(self, now: float, text: str) -> None:
        self.events.append((now, text))
        del self.events[:-FAULTS_KEPT]

    def shown(self, now: float) -> list[str]:
        return [text for t, text in self.events if now - t <= FAULT_SHOWN_S]


class GeometryFigures:
    """GSI of all four wheels, support margin (m) and footprint width (m) at the legs' angles,
    recomputed only when a leg has moved more than :data:`GEOMETRY_REFRESH` (they cost ms)."""

    def __init__(self, desc: RobotDescription, kp: KinematicParams) -> None:
        self.desc = desc
        self.kp = kp
        self._legs = (math.inf, math.inf)
        self._figures = (0.0, 0.0, 0.0)

    def at(self, phi1: float, phi2: float) -> tuple[float, float, float]:
        if max(abs(phi1 - self._legs[0]), abs(phi2 - self._legs[1])) > GEOMETRY_REFRESH:
            self._legs = (phi1, phi2)
            self._figures = (
                gsi_by_set(self.kp, phi1, phi2)["1234"],
                geometry.balance(self.desc, phi1, phi2).support_margin,
                geometry.footprint_width(self.desc, phi1, phi2),
            )
        return self._figures


class LoopFigures:
    """Tick start times over the last second and the lateness of the last 1000 tick starts."""

    def __init__(self, rate_hz: float) -> None:
        self._ticks: deque[float] = deque(maxlen=int(rate_hz) + 1)
        self._lateness: deque[float] = deque(maxlen=1000)

    def ticked(self, now: float) -> None:
        self._ticks.append(now)

    def started_late(self, seconds: float) -> None:
        self._lateness.append(seconds)

    def figures(self) -> tuple[float, float]:
        """Achieved loop rate over the last second (Hz) and p99 lateness of tick starts (ms)."""
        times = self._ticks
        hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
        late = sorted(self._lateness)
        p99 = late[int(0.99 * (len(late) - 1))] * 1e3 if late else 0.0
        return hz, p99


def servo_reports(states: Mapping[str, ServoState]) -> tuple[ServoReport, ...]:
    return tuple(
        ServoReport(s.name, s.id, s.position, s.velocity, s.current, s.voltage, s.temperature,
                    int(s.hardware_error), s.torque, "" if s.fault.value == "ok" else s.fault.value)
        for s in states.values()
    )


def battery_voltage(states: Mapping[str, ServoState]) -> float:
    """The mean input voltage the servos read fresh (V), 0 if none did."""
    volts = [s.voltage for s in states.values() if s.fresh and s.voltage > 0]
    return float(np.mean(volts)) if volts else 0.0
