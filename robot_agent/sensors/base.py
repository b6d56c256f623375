"""The sensor interface: what a sensor hands the agent's loop, and when.

Every tick the loop asks each sensor for the readings that are ready (:meth:`Sensor.poll`). A
simulated sensor samples its world when it is due; a driver hands over what its own thread has
received since the last poll. Either way the loop does not wait: a poll returns at once, most
often with nothing.

Frames and units
----------------
- A reading is stamped on the robot's clock (the loop's time, s): a driver maps the sensor's own
  time stamps to it.
- A reading lies in the sensor's own frame, ``Sensor.frame``: one of the frames the agent
  publishes on tf (``lidar_front``, ``lidar_top``, ``gamma``; x forward, y left, z up, REP 103).
  The agent places it with the pose it publishes (the map's frame) and sends it on
  ``Sensor.topic`` (robot_agent.wire.keys).
- :class:`LidarScan`: one scan of a planar LiDAR as sensor_msgs/LaserScan carries it. Beam i
  points at angle_min + i * angle_increment (rad) about the frame's +z, counter-clockwise from
  +x; ranges in m, REP 117 (+inf: no return or beyond range_max; -inf: nearer than range_min).
- :class:`~robot_agent.model.detector.GammaReading`: one counting interval of the gamma detector.
  From a sensor its pose is its frame's: the detector at the origin, its boresight the frame's +x
  (:data:`DETECTOR_POSITION`, :data:`DETECTOR_BORESIGHT`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from robot_agent.model.detector import GammaReading
from robot_agent.model.frames import JointPositions

# A gamma reading's pose in the detector's own frame.
DETECTOR_POSITION = np.zeros(3)
DETECTOR_BORESIGHT = np.array([1.0, 0.0, 0.0])
DETECTOR_POSITION.setflags(write=False)  # shared by every reading: nobody may change them
DETECTOR_BORESIGHT.setflags(write=False)


@dataclass(frozen=True, slots=True)
class LidarScan:
    """One scan of a planar LiDAR, in its frame (see the module docstring)."""

    stamp: float  # s, robot clock: when the scan was taken
    ranges: np.ndarray  # (beams,) m, REP 117
    angle_min: float  # rad, beam 0
    angle_increment: float  # rad between beams
    range_min: float  # m
    range_max: float  # m
    scan_time: float  # s between scans


Reading = LidarScan | GammaReading


class Sensor(Protocol):
    """One sensor of the robot, as the loop sees it."""

    topic: str  # the wire key its readings go out on
    frame: str  # the tf frame its readings are in

    def poll(self, now: float, joints: JointPositions) -> Sequence[Reading]:
        """The readings ready since the last poll, oldest first (often none); never blocks.
        ``joints`` are the joint positions last read: a simulated sensor places itself with
        them, a driver has no use for them."""
        ...

    def faults(self) -> tuple[str, ...]:
        """What is wrong with the sensor now (unplugged, timing out, bad data), for status."""
        return ()
