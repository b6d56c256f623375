"""Map building off Zenoh's threads: scans and gamma readings queue here, a worker places them.

Zenoh's callbacks only append to bounded queues (drop-oldest when the worker falls behind; the
drops are counted and shown). The worker places each scan with the sensor pose at the scan's
stamp (PoseBuffer), inserts the points into the chunked VoxelMap and the gamma readings into
the GammaLayer, and now and then re-runs the source estimate. One lock guards the mapping
objects (they do not lock themselves); the render thread takes it only with a timeout, so a
slow estimate never stalls the 3D view.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from groundstation.mapping.gamma import GammaLayer, GammaReading, SourceEstimate, SourceEstimator
from groundstation.mapping.poses import PoseBuffer
from groundstation.mapping.scans import scan_points
from groundstation.mapping.voxels import VoxelMap
from robot_agent.description import RobotDescription
from robot_agent.wire import messages as m

log = logging.getLogger("mirrax.station.map")

SCAN_FRAMES = {"scan_front": "lidar_front", "scan_top": "lidar_top"}
# A scan whose pose is not known yet (newer than the last odom) waits this long for it (s).
POSE_WAIT_S = 0.3


@dataclass(frozen=True)
class MapConfig:
    voxel_size: float = 0.02
    chunk_size: float = 1.0
    max_voxels: int = 5_000_000
    scan_queue: int = 400  # 10 s of the top LiDAR at 40 Hz
    estimate_period_s: float = 2.0
    pose_horizon_s: float = 10.0
    gamma_capacity: int = 20_000  # readings kept (33 min at 10 Hz); the estimator uses the newest


@dataclass(frozen=True, slots=True)
class QueuedScan:
    topic: str
    stamp: float
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    arrived: float


@dataclass
class MapStats:
    scans_in: int = 0
    scans_placed: int = 0
    scans_dropped: int = 0  # the queue was full: the oldest went
    scans_unplaced: int = 0  # no pose at the scan's stamp
    points_in: int = 0
    gamma_readings: int = 0
    queue_len: int = 0
    worker_ms: float = 0.0  # mean time to place and insert one scan
    estimate_ms: float = 0.0
    voxels: int = 0
    memory_bytes: int = 0
    chunks: int = 0


@dataclass(frozen=True, slots=True)
class LiveScan:
    topic: str
    stamp: float
    points: np.ndarray  # (N, 3) float32 in odom


@dataclass
class GammaTrack:
    """Drawing data of every gamma reading: detector position, boresight, dead-time corrected rate."""

    positions: list[np.ndarray] = field(default_factory=list)
    boresights: list[np.ndarray] = field(default_factory=list)
    rates: list[float] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class _Bounds:
    """A stand-in for the voxel map that answers bounds() (all the estimator asks of it)."""

    value: tuple[np.ndarray, np.ndarray] | None

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.value


class MapBuilder:
    def __init__(self, desc: RobotDescription, config: MapConfig | None = None) -> None:
        self.desc = desc
        self.config = config or MapConfig()
        c = self.config
        self.lock = threading.Lock()
        self.poses = PoseBuffer(desc, horizon_s=c.pose_horizon_s)
        self.voxels = VoxelMap(voxel_size=c.voxel_size, chunk_size=c.chunk_size, max_voxels=c.max_voxels)
        self.gamma = GammaLayer(capacity=c.gamma_capacity)
        self.estimator = SourceEstimator(desc)
        self.track = GammaTrack()
        self.estimate: SourceEstimate | None = None
        self.estimate_seq = 0
        self.stats = MapStats()
        self._scans: deque[QueuedScan] = deque()
        self._gamma_in: deque[GammaReading] = deque(maxlen=10_000)
        self._live: dict[str, LiveScan] = {}
        self._live_lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._dirty: set = set()
        self._known: set = set()
        self._readings_at_estimate = 0
        self._last_estimate = 0.0
        self._worker_times: deque[float] = deque(maxlen=200)
        self._recent_gamma: deque[tuple[float, np.ndarray, np.ndarray, float]] = deque(maxlen=20)
        self._cone_cos = float(np.cos(np.radians(desc.sensors.gamma.collimator_fwhm_deg / 2)))

    # -- input, from Zenoh's threads ----------------------------------------------------------

    def add_odom(self, stamp: float, x: float, y: float, theta: float) -> None:
        with self.lock:
            self.poses.add_odom(stamp, x, y, theta)

    def add_joints(self, stamp: float, positions: dict[str, float]) -> None:
        with self.lock:
            self.poses.add_joints(stamp, positions)

    def add_scan(self, scan: QueuedScan) -> None:
        with self._live_lock:
            self.stats.scans_in += 1
            if len(self._scans) >= self.config.scan_queue:
                self._scans.popleft()
                self.stats.scans_dropped += 1
            self._scans.append(scan)
        self._wake.set()

    def add_gamma(self, reading: GammaReading) -> None:
        self._gamma_in.append(reading)
        self._wake.set()

    def add_message(self, topic: str, msg: object, arrived: float | None = None) -> None:
        """Feed one decoded telemetry message (live from the link, or replayed from a mission
        file): the one path by which odom, joint_states, scans and gamma reach the map."""
        if topic == "odom":
            self.add_odom(m.header_stamp_s(msg), *m.odometry_to_pose2d(msg))
        elif topic == "joint_states":
            self.add_joints(m.header_stamp_s(msg), m.joint_positions(msg))
        elif topic in SCAN_FRAMES:
            self.add_scan(QueuedScan(topic, m.header_stamp_s(msg), np.asarray(msg.ranges, dtype=np.float32),
                                     msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max,
                                     time.monotonic() if arrived is None else arrived))
        elif topic == "gamma":
            self.add_gamma(m.read_gamma_counts(msg))

    # -- output, for the render thread --------------------------------------------------------

    def live_scan(self, topic: str) -> LiveScan | None:
        with self._live_lock:
            return self._live.get(topic)

    def take_dirty(self) -> set:
        """Chunk keys changed since the last call (the worker collects them from the map)."""
        with self._live_lock:
            out, self._dirty = self._dirty, set()
        return out

    def all_chunks(self) -> set:
        """Every chunk key the map has reported (to redraw the whole map, e.g. on a colour change)."""
        with self._live_lock:
            return set(self._known)

    def chunk(self, key, timeout: float = 0.05) -> tuple[np.ndarray, np.ndarray | None] | None:
        """(points float32, values or None) of one chunk; None if the map is busy (try later)."""
        if not self.lock.acquire(timeout=timeout):
            return None
        try:
            return self.voxels.chunk_points(key), self.voxels.chunk_values(key)
        finally:
            self.lock.release()

    def gamma_since(self, start: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, boresights, rates) of the readings from index ``start`` on."""
        with self._live_lock:
            t = self.track
            n = len(t.rates)
            if start >= n:
                return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
            return np.array(t.positions[start:n]), np.array(t.boresights[start:n]), np.array(t.rates[start:n])

    # -- the worker -----------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="station-mapper", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            try:
                self._drain_gamma()
                self._drain_scans()
                self._maybe_estimate()
            except Exception:  # noqa: BLE001 - keep mapping whatever one message did
                log.exception("map worker: a scan or reading could not be processed")

    def _drain_gamma(self) -> None:
        while self._gamma_in:
            r = self._gamma_in.popleft()
            self.gamma.append(r)
            rate = r.counts / r.live_time_s if r.live_time_s > 0 else 0.0
            self._recent_gamma.append((r.stamp, np.asarray(r.position, dtype=np.float64),
                                       np.asarray(r.boresight, dtype=np.float64), float(rate)))
            with self._live_lock:
                self.track.positions.append(np.asarray(r.position, dtype=np.float64))
                self.track.boresights.append(np.asarray(r.boresight, dtype=np.float64))
                self.track.rates.append(float(rate))
                self.stats.gamma_readings += 1

    def drain(self, *, final: bool = False) -> None:
        """Place what can be placed now, in the caller's thread (offline replay: export, review).

        Scans whose pose has not been fed yet stay queued for a later call; with ``final`` they
        are counted unplaced. No waiting on the wall clock, unlike the live worker.
        """
        self._drain_gamma()
        self._drain_scans(offline=True, final=final)

    def _drain_scans(self, *, offline: bool = False, final: bool = False) -> None:
        while offline or not self._stop.is_set():
            with self._live_lock:
                if not self._scans:
                    self.stats.queue_len = 0
                    return
                scan = self._scans[0]
                self.stats.queue_len = len(self._scans)
            t0 = time.perf_counter()
            with self.lock:
                covered = self.poses.covered_until
            # Place a scan only once odom and joints bracket its stamp, so that it lands the same
            # live, in an export and in review whatever order and batching the messages came in.
            if not final and (covered is None or scan.stamp > covered):
                if offline:
                    return  # its pose comes later in the file
                if time.monotonic() - scan.arrived < POSE_WAIT_S:
                    self._wake.wait(0.02)  # the pose at this stamp has not arrived yet
                    continue
            with self.lock:
                pose = self.poses.sensor_at(SCAN_FRAMES[scan.topic], scan.stamp)
            with self._live_lock:
                if self._scans and self._scans[0] is scan:
                    self._scans.popleft()
            if pose is None:
                self.stats.scans_unplaced += 1
                continue
            pts = scan_points(scan.ranges, scan.angle_min, scan.angle_increment, pose,
                              range_min=scan.range_min, range_max=scan.range_max)
            values = self._gamma_values(scan, pts) if scan.topic == "scan_top" else None
            with self.lock:
                changed = set(self.voxels.insert(pts, values)) | set(self.voxels.take_dirty())
                self.stats.voxels = len(self.voxels)
            with self._live_lock:
                self._dirty |= set(changed)
                self._known |= set(changed)
                self._live[scan.topic] = LiveScan(scan.topic, scan.stamp, pts.astype(np.float32))
                self.stats.scans_placed += 1
                self.stats.points_in += len(pts)
            self._worker_times.append(time.perf_counter() - t0)
            self.stats.worker_ms = 1e3 * float(np.mean(self._worker_times))

    def _gamma_values(self, scan: QueuedScan, pts: np.ndarray) -> np.ndarray | None:
        """The gamma rate seen when looking at each point: the reading nearest the scan's stamp,
        for the points inside the collimator's cone (half the FWHM off the boresight); NaN for
        the others. The detector sits beside the top LiDAR and looks along its scan plane."""
        recent = self._recent_gamma
        if not recent or len(pts) == 0:
            return None
        stamp, position, boresight, rate = min(recent, key=lambda r: abs(r[0] - scan.stamp))
        if abs(stamp - scan.stamp) > 0.5:
            return None
        d = pts - position
        norm = np.linalg.norm(d, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = (d @ boresight) / norm
        inside = cos >= self._cone_cos
        if not inside.any():
            return None
        return np.where(inside, rate, np.nan)

    def _maybe_estimate(self) -> None:
        n = self.stats.gamma_readings
        now = time.monotonic()
        if n < 10 or n == self._readings_at_estimate or now - self._last_estimate < self.config.estimate_period_s:
            return
        self._last_estimate = now
        self._readings_at_estimate = n
        t0 = time.perf_counter()
        with self.lock:
            bounds = self.voxels.bounds()
            self.stats.memory_bytes = int(self.voxels.memory_bytes())
        # The estimator needs only the map's bounds: it runs outside the map lock (the gamma
        # layer is written by this thread only).
        est = self.estimator.estimate(self.gamma, _Bounds(bounds))
        self.stats.estimate_ms = 1e3 * (time.perf_counter() - t0)
        if est is not None:
            self.estimate = est
            self.estimate_seq += 1
