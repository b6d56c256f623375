"""The agent's pose: wheel odometry, the map -> odom correction, and the source that sets it.

Frames (REP 105): odom -> base_link is wheel odometry, smooth and drifting; map -> odom is the
correction that makes map -> base_link the pose the robot acts on and publishes (``x``). The
correction comes from the selected pose source:

- ``scan_matching`` (the default wherever the robot has a front LiDAR, the simulator too):
  the localizer's (robot_agent.localization), which matches the front scans against its own map;
- ``odometry``: held where it was when odometry was selected, so the pose does not jump;
- ``ground_truth`` (the simulator only, for comparisons): truth o^-1, so the pose is the truth.

The localizer runs whatever the source (its health is in status, and ground truth against it is
what a comparison measures), in its own thread so that a match (about 10 ms) never delays the
loop; it takes the newest front scan, with odometry's pose at the scan's stamp, and drops the
ones it had no time for. With a stepped clock it runs in the loop's thread instead, so that a
simulated run is repeatable.
"""

from __future__ import annotations

import logging
import math
import threading

import numpy as np

from robot_agent.agent.odometry import WheelOdometry
from robot_agent.description import RobotDescription
from robot_agent.localization import FilterHealth, KeyframeMap, PoseFilter, ScanMatcher, scan_points_2d, se2
from robot_agent.localization.scan_matching import MatcherConfig
from robot_agent.model import frames
from robot_agent.model.kinematics import KinematicParams
from robot_agent.sensors import LidarScan

log = logging.getLogger("mirrax.localization")

# A scan joins the map when the estimate has moved this far from the last keyframe's, and either
# its match was used or it overlapped the map too little to match (new ground, mapped on dead
# reckoning, as any SLAM maps it); never when its match was gated out (something is wrong).
KEYFRAME_STEP_M = 0.2
KEYFRAME_TURN_RAD = math.radians(10.0)
# While the front leg turns, its LiDAR sweeps: such a scan is not matched (the leg's angle at the
# scan's instant is known only to the servo's read), odometry carries the pose over the fold.
LEG_STILL_RAD_S = 0.05


class Localizer:
    """Front scans in, the map -> odom correction and its health out (see the module docstring)."""

    def __init__(self, desc: RobotDescription, map_pose: np.ndarray, odom_pose: np.ndarray, *,
                 synchronous: bool = False) -> None:
        self.desc = desc
        self.matcher = ScanMatcher(MatcherConfig(noise_floor_m=desc.sensors.lidar_front.noise_m))
        self.map = KeyframeMap(self.matcher.config)
        self.filter = PoseFilter(map_pose, odom_pose)
        self.synchronous = synchronous
        self._keyframe_pose: np.ndarray | None = None
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._pending: tuple[LidarScan, np.ndarray, float, float] | None = None
        self._correction = self.filter.correction()
        self._health = self.filter.health()
        self.dropped = 0
        self._stopping = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if not self.synchronous and self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mirrax-localizer", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        with self._wake:
            self._stopping = True
            self._wake.notify()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def offer(self, scan: LidarScan, odom_pose: np.ndarray, leg_2: float, leg_2_rate: float = 0.0) -> None:
        """A front scan, odometry's pose at its stamp and the front leg's angle and rate (the
        LiDAR rides on it)."""
        item = (scan, np.array(odom_pose[:3], dtype=float), float(leg_2), float(leg_2_rate))
        if self.synchronous:
            self._process(*item)
            return
        with self._wake:
            if self._pending is not None:
                self.dropped += 1
            self._pending = item
            self._wake.notify()

    @property
    def correction(self) -> np.ndarray:
        with self._lock:
            return self._correction.copy()

    def health(self) -> FilterHealth:
        with self._lock:
            return self._health

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._stopping:
                    self._wake.wait()
                if self._stopping:
                    return
                item, self._pending = self._pending, None
            try:
                self._process(*item)
            except Exception:  # noqa: BLE001 - a bad scan must not end localization
                log.exception("scan match failed")

    def _process(self, scan: LidarScan, odom_pose: np.ndarray, leg_2: float, leg_2_rate: float) -> None:
        mount = frames.front_lidar_in_base(self.desc, leg_2)
        points = scan_points_2d(scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max)
        in_base = points @ mount[:2, :2].T + mount[:2, 3]
        f = self.filter
        f.predict(odom_pose)
        if len(self.map) == 0:  # the first scan starts the map where the robot starts
            self._add_keyframe(in_base, f.x)
        elif abs(leg_2_rate) <= LEG_STILL_RAD_S:
            wide, narrow = self.matcher.config.correspondence_m
            match = self.matcher.match(in_base, f.x, self.map, f.search_radius(narrow, wide))
            used = f.update(match)
            new_ground = not match.ok and match.fitness < self.matcher.config.min_fitness
            if (used or new_ground) and self._moved(f.x):
                self._add_keyframe(in_base, f.x)
        with self._lock:
            self._correction = f.correction()
            self._health = f.health()

    def _moved(self, pose: np.ndarray) -> bool:
        if self._keyframe_pose is None:
            return True
        d = se2.between(self._keyframe_pose, pose)
        return math.hypot(d[0], d[1]) >= KEYFRAME_STEP_M or abs(d[2]) >= KEYFRAME_TURN_RAD

    def _add_keyframe(self, in_base: np.ndarray, pose: np.ndarray) -> None:
        self.map.add(in_base @ se2.rotation(pose[2]).T + pose[:2])
        self._keyframe_pose = pose.copy()


class PoseKeeper:
    """Odometry, the correction and the selected source; ``x`` is the pose the robot acts on."""

    def __init__(self, desc: RobotDescription, kp: KinematicParams, start: np.ndarray, source: str, *,
                 localize: bool, synchronous: bool = False) -> None:
        self.odometry = WheelOdometry(kp, start)  # the odom frame is the map's at start
        self.correction = np.zeros(3)
        self.source = source
        self.localizer = Localizer(desc, start[:3], start[:3], synchronous=synchronous) if localize else None
        self.x = np.array(start, dtype=float)

    def start(self) -> None:
        if self.localizer is not None:
            self.localizer.start()

    def stop(self) -> None:
        if self.localizer is not None:
            self.localizer.stop()

    def update(self, dt: float, wheel_rates: np.ndarray, legs: np.ndarray, leg_rates: np.ndarray,
               truth: np.ndarray | None) -> np.ndarray:
        """Integrate odometry over ``dt`` and set ``x`` from the source; returns x."""
        if dt > 0:
            self.odometry.update(dt, wheel_rates, legs, leg_rates)
        o = self.odometry.x
        if self.source == "ground_truth" and truth is not None:
            self.correction = se2.compose(truth[:3], se2.inverse(o[:3]))
        elif self.source == "scan_matching" and self.localizer is not None:
            self.correction = self.localizer.correction
        self.x = np.concatenate([se2.compose(self.correction, o[:3]), o[3:]])
        return self.x

    def front_scan(self, scan: LidarScan, leg_2: float) -> None:
        if self.localizer is not None:
            self.localizer.offer(scan, self.odometry.x, leg_2, float(self.odometry.velocity[4]))

    def health(self) -> FilterHealth | None:
        return self.localizer.health() if self.localizer is not None else None

    def status_fields(self) -> dict[str, str | float]:
        """The localization's fields of RobotStatus (empty ones without a localizer)."""
        h = self.health()
        if h is None:
            return {}
        sx, sy, st = h.std
        return {"localization": h.state, "match_fitness": h.fitness, "match_rmse_m": h.rmse_m,
                "pose_std_m": max(sx, sy), "pose_std_rad": st}
