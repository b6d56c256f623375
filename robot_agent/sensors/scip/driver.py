"""The driver of a Hokuyo LiDAR over SCIP 2.0: a :class:`~robot_agent.sensors.Sensor` for the agent.

A background thread owns the link (robot_agent.sensors.scip.link) and, on every (re)connection:

1. QT then RS: stop whatever a previous client left streaming, laser off, timer zeroed (replies of
   an old stream still in flight are skipped by their echo);
2. VV, PP, II: who it is; PP must match what the description expects of this LiDAR (beams, field
   of view within two steps, scan rate, and a measuring range that covers the description's),
   else a "model mismatch" fault and no scans;
3. TM0, several TM1 round trips, TM2: the sensor's 24-bit millisecond timer mapped to the robot
   clock with the round trip of least delay (the sensor read its timer about half-way through it);
   while it streams, the sensor's clock drift is followed from the scans themselves
   (:class:`DriftTracker`), so stamps stay true over an hour-long mission;
4. BM (laser on), then MD (3-character distances; MS, 2-character, if asked) for every step
   AMIN..AMAX, endlessly.

Each scan becomes a :class:`~robot_agent.sensors.LidarScan` stamped on the robot clock from the
sensor's own time stamp (the timer's wrap every 2**24 ms resolved against the arrival time), in
the sensor's frame: step i at (i - AFRT) * 2 pi / ARES rad, counter-clockwise; ranges in m, REP 117
as the simulator gives them (an error code below DMIN is +inf, no return; the UTM-30LX class's
near-end code -inf); range_min/max from DMIN/DMAX.

Faults (:meth:`HokuyoLidar.faults`): "unplugged" while the link is down or cannot be opened;
"timeout" when no scan came for ``timeout_scans`` scan periods (then it reconnects); "bad
checksum" (the scan is skipped and counted) and "sensor error status" for ``fault_hold_s`` after
the last one; "model mismatch". It reconnects with exponential backoff, never raises into the
agent's loop, and :meth:`HokuyoLidar.poll` never blocks.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robot_agent.description import Lidar, RobotDescription
from robot_agent.model.frames import JointPositions
from robot_agent.sensors.base import LidarScan
from robot_agent.sensors.scip import protocol as p
from robot_agent.sensors.scip.link import Link, LinkClosed, LinkTarget, parse_url

__all__ = ["SENSORS", "DriftTracker", "DriverStats", "HokuyoLidar", "TimeSync"]

# sensor name -> (wire topic, tf frame, the description's field)
SENSORS = {"front": ("scan_front", "lidar_front", "lidar_front"), "top": ("scan_top", "lidar_top", "lidar_top")}
REPLY_TIMEOUT_S = 1.0  # a command's reply (RS can take a moment on a real URG)
READ_SLICE_S = 0.05  # how long one read waits: how quickly stop() is heard
FOV_TOLERANCE_STEPS = 2  # the URG-04LX's 681 steps span 239.4 deg, described as 240
TIMER_PERIOD_S = p.TIMER_MODULUS / 1000.0
DRIFT_BIN_S = 0.5  # the least lateness of each half second is a point on the drift line
DRIFT_BINS = 16  # the line through the last 8 s of them
DRIFT_MAX_PPM = 2000.0  # far past a crystal's tens of ppm; what a stalled host can move the stamps by


class SetupError(RuntimeError):
    pass


class ScanTimeout(SetupError):
    pass


@dataclass
class DriverStats:
    connects: int = 0
    scans: int = 0
    checksum_errors: int = 0
    status_errors: int = 0
    timeouts: int = 0
    dropped: int = 0  # scans the agent did not poll before the queue filled


@dataclass(frozen=True, slots=True)
class TimeSync:
    """Robot time (s) at sensor timer 0 of the current 2**24 ms epoch, and the round trip it came from."""

    offset: float
    round_trip: float

    def stamp(self, timer_ms: int, received: float) -> float:
        """Robot time of a sensor time stamp, taking the wrap nearest before ``received``."""
        t = self.offset + timer_ms / 1000.0
        return t + round((received - t) / TIMER_PERIOD_S) * TIMER_PERIOD_S


class DriftTracker:
    """The sensor's clock drift since the time sync, from how late each scan arrives.

    A scan's lateness, its arrival less the robot time its stamp maps to, is a fixed part (the scan
    and its transfer), plus a delay that is never negative (queues, scheduling), plus the drift of
    the sensor's crystal since the sync (tens of ppm: 0.1-0.4 s in an hour). So the least lateness
    of each ``bin_s`` lies on a line whose slope is the drift. The line through the last ``bins`` of
    them, less the least lateness of the first, is the correction; it moves at most ``max_ppm`` of
    the time elapsed, so a host that stalls (every scan late for a while) moves the stamps by
    milliseconds, not by the stall.
    """

    def __init__(self, bin_s: float = DRIFT_BIN_S, bins: int = DRIFT_BINS, max_ppm: float = DRIFT_MAX_PPM) -> None:
        self.bin_s = bin_s
        self.max_rate = max_ppm * 1e-6
        self._floors: collections.deque[tuple[float, float]] = collections.deque(maxlen=bins)  # (arrival, lateness)
        self._bin_end: float | None = None
        self._bin: tuple[float, float] | None = None  # the least lateness of the bin being filled
        self._base: float | None = None  # the fixed part: the least lateness of the first bin
        self._correction = 0.0
        self._last: float | None = None

    @property
    def correction(self) -> float:
        """Seconds added to the synced stamps now (positive: the sensor's clock runs slow)."""
        return self._correction

    def stamp(self, nominal: float, received: float) -> float:
        """The drift-corrected robot time of a scan stamped ``nominal`` by the time sync."""
        late = received - nominal
        if self._bin_end is None:
            self._bin_end = received + self.bin_s
        if received >= self._bin_end:  # the bin is complete: its floor is one point of the line
            if self._bin is not None:
                if self._base is None:
                    self._base = self._bin[1]
                self._floors.append(self._bin)
            self._bin, self._bin_end = None, received + self.bin_s
        if self._bin is None or late < self._bin[1]:
            self._bin = (received, late)
        if self._base is not None and len(self._floors) >= 2:
            t = np.array([f[0] for f in self._floors])
            y = np.array([f[1] for f in self._floors])
            slope, at = np.polyfit(t - t[-1], y, 1)
            target = float(at + slope * (received - t[-1])) - self._base
            step = self.max_rate * max(received - (self._last if self._last is not None else received), 0.0)
            self._correction += min(max(target - self._correction, -step), step)
        self._last = received
        return nominal + self._correction


def check_model(params: p.SensorParams, expect: Lidar) -> list[str]:
    """What in PP does not match the description's LiDAR (empty: it matches)."""
    problems = []
    if params.steps != expect.beams:
        problems.append(f"{params.steps} steps, expected {expect.beams} beams")
    fov_deg = math.degrees(params.fov)
    if abs(fov_deg - expect.fov_deg) > FOV_TOLERANCE_STEPS * math.degrees(params.step_angle):
        problems.append(f"field of view {fov_deg:.1f} deg, expected {expect.fov_deg:g}")
    rate = params.scan_rpm / 60.0
    if not math.isclose(rate, expect.rate_hz, rel_tol=0.01):
        problems.append(f"{rate:g} scans/s, expected {expect.rate_hz:g}")
    lo, hi = params.dmin / 1000.0, params.dmax / 1000.0
    if expect.range_m.lo < lo - 1e-9 or expect.range_m.hi > hi + 1e-9:
        problems.append(f"range {lo:g}-{hi:g} m does not cover {expect.range_m.lo:g}-{expect.range_m.hi:g} m")
    return problems


class _Replies:
    """Whole replies from a link, each with the robot time it was complete at."""

    def __init__(self, link: Link, clock: Callable[[], float], stop: threading.Event) -> None:
        self.link = link
        self.clock = clock
        self.stop = stop
        self.buf = bytearray()

    def next(self, timeout: float) -> tuple[bytes, float] | None:
        """The next reply block, or None after ``timeout`` s (or on stop)."""
        deadline = time.monotonic() + timeout
        while True:
            block, used = p.split_reply(self.buf)
            if block is not None:
                del self.buf[:used]
                return block, self.clock()
            left = deadline - time.monotonic()
            if left <= 0 or self.stop.is_set():
                return None
            self.buf += self.link.read(min(left, READ_SLICE_S))

    def command(self, request: bytes, timeout: float = REPLY_TIMEOUT_S) -> p.Reply:
        """Send ``request`` and return its reply, skipping replies to anything else (an old stream's)."""
        echo = request.rstrip(b"\n")
        self.link.write(request)
        deadline = time.monotonic() + timeout
        while True:
            got = self.next(deadline - time.monotonic())
            if got is None:
                raise SetupError(f"no reply to {echo.decode('ascii', 'replace')} within {timeout:g} s")
            block, _ = got
            if block.lstrip(p.LF).split(p.LF, 1)[0] != echo:
                continue
            return p.parse_reply(block)


class HokuyoLidar:
    """A Hokuyo LiDAR at ``url`` (``scip:PATH`` or ``scip:tcp://HOST:PORT``) as a Sensor.

    ``clock`` gives robot time (the agent's clock); ``expect`` is the description's LiDAR to check
    PP against (None: no check); ``chars`` 3 streams MD, 2 streams MS. The thread starts at once
    unless ``start=False``; :meth:`stop` (or :meth:`close`) ends it."""

    def __init__(
        self,
        url: str,
        topic: str,
        frame: str,
        clock: Callable[[], float],
        *,
        expect: Lidar | None = None,
        chars: int = 3,
        timeout_scans: float = 10.0,
        sync_rounds: int = 8,
        backoff_s: tuple[float, float] = (0.1, 5.0),
        connect_timeout_s: float = 1.0,
        fault_hold_s: float = 2.0,
        queue: int = 64,
        start: bool = True,
    ) -> None:
        if chars not in (2, 3):
            raise ValueError(f"chars must be 2 (MS) or 3 (MD), got {chars}")
        self.url = url
        self.target: LinkTarget = parse_url(url)  # a bad URL is the caller's error, at once
        self.topic = topic
        self.frame = frame
        self.clock = clock
        self.expect = expect
        self.chars = chars
        self.timeout_scans = timeout_scans
        self.sync_rounds = sync_rounds
        self.backoff_s = backoff_s
        self.connect_timeout_s = connect_timeout_s
        self.fault_hold_s = fault_hold_s
        self.stats = DriverStats()
        self.params: p.SensorParams | None = None
        self.version: p.VersionInfo | None = None
        self.state: p.SensorState | None = None
        self.sync: TimeSync | None = None
        self.drift = DriftTracker()
        self.connected = False
        self._queue: collections.deque[LidarScan] = collections.deque(maxlen=queue)
        self._lock = threading.Lock()
        self._down: str | None = "unplugged: not connected yet"  # the link's state, while not streaming
        self._held: dict[str, tuple[str, float]] = {}  # kind -> (fault line, robot time it lapses)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    @classmethod
    def from_url(cls, url: str, desc: RobotDescription, sensor: str, clock: Callable[[], float],
                 **kwargs: object) -> HokuyoLidar:
        """The ``sensor`` ("front" or "top") LiDAR of ``desc`` at ``url``: its topic, frame and spec."""
        if sensor not in SENSORS:
            raise ValueError(f"unknown LiDAR {sensor!r}: expected one of {', '.join(SENSORS)}")
        topic, frame, field_name = SENSORS[sensor]
        return cls(url, topic, frame, clock, expect=getattr(desc.sensors, field_name), **kwargs)

    # -- the Sensor interface ---------------------------------------------------------------------

    def poll(self, now: float, joints: JointPositions | None = None) -> list[LidarScan]:
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def faults(self) -> tuple[str, ...]:
        now = self.clock()
        with self._lock:
            lines = [self._down] if self._down else []
            lines += [line for line, until in self._held.values() if until > now]
        return tuple(f"{self.frame}: {line}" for line in lines)

    # -- lifecycle --------------------------------------------------------------------------------

    def start(self) -> HokuyoLidar:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"scip {self.frame} {self.target}", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join()

    close = stop

    def __enter__(self) -> HokuyoLidar:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the thread -------------------------------------------------------------------------------

    def _set(self, *, down: str | None) -> None:
        with self._lock:
            self._down = down

    def _hold(self, kind: str, line: str) -> None:
        with self._lock:
            self._held[kind] = (line, self.clock() + self.fault_hold_s)

    def _run(self) -> None:
        delay = self.backoff_s[0]
        while not self._stop.is_set():
            try:
                link = Link(self.target, self.connect_timeout_s)
            except OSError as exc:
                self._set(down=f"unplugged: cannot open {self.target}: {_one_line(exc)}")
            else:
                try:
                    self.stats.connects += 1
                    if self._session(link):
                        delay = self.backoff_s[0]  # it streamed: the next failure starts the backoff afresh
                except LinkClosed as exc:
                    self._set(down=f"unplugged: {_one_line(exc)}")
                except ScanTimeout as exc:
                    self._set(down=_one_line(exc))
                except (SetupError, p.ScipError) as exc:
                    self._set(down=f"no data: {_one_line(exc)}")
                except Exception as exc:  # never into the agent's loop: report it and reconnect
                    self._set(down=f"driver error: {exc!r}")
                finally:
                    self.connected = False
                    self._quiet(link)
            if self._stop.wait(delay):
                return
            delay = min(delay * 2, self.backoff_s[1])

    def _quiet(self, link: Link) -> None:
        """Laser off on the way out (best effort), then close."""
        if self._stop.is_set():
            try:
                link.write(b"QT\n")
            except OSError:
                pass
        link.close()

    def _session(self, link: Link) -> bool:
        """Set the sensor up and stream until the link fails or stop(); True if scans came."""
        r = _Replies(link, self.clock, self._stop)
        link.discard_input()
        for cmd in (b"QT\n", b"RS\n"):
            _expect_ok(r.command(cmd))
        self.version = p.VersionInfo.from_reply(_expect_ok(r.command(b"VV\n")))
        params = p.SensorParams.from_reply(_expect_ok(r.command(b"PP\n")))
        self.state = p.SensorState.from_reply(_expect_ok(r.command(b"II\n")))
        self.params = params
        if self.expect is not None:
            problems = check_model(params, self.expect)
            if problems:
                self._set(down=f"model mismatch: {params.model}: {'; '.join(problems)}")
                self._stop.wait(self.backoff_s[1])  # a wrong sensor on this port: look again later
                return False
        self.sync = self._sync_time(r)
        self.drift = DriftTracker()  # a new sync: drift counts from it
        bm = r.command(b"BM\n")
        if bm.status not in (p.OK, p.BM_ALREADY_ON):
            raise SetupError(f"BM (laser on) answered {bm.status}: {p.status_text(bm.status)}")
        req = p.ScanRequest("MD" if self.chars == 3 else "MS", params.amin, params.amax)
        _expect_ok(r.command(req.encode()))
        self.connected = True
        return self._stream(r, req, params)

    def _sync_time(self, r: _Replies) -> TimeSync:
        tm0 = r.command(b"TM0\n")
        if tm0.status not in (p.OK, p.TM_ALREADY_ON):
            raise SetupError(f"TM0 answered {tm0.status}")
        best: TimeSync | None = None
        for _ in range(self.sync_rounds):
            t0 = self.clock()
            reply = _expect_ok(r.command(b"TM1\n"))
            t1 = self.clock()
            ms = p.decode_timestamp_reply(reply)
            sample = TimeSync((t0 + t1) / 2 - ms / 1000.0, t1 - t0)
            if best is None or sample.round_trip < best.round_trip:
                best = sample
        _expect_ok(r.command(b"TM2\n"))
        assert best is not None
        return best

    def _stream(self, r: _Replies, req: p.ScanRequest, params: p.SensorParams) -> bool:
        prefix = req.echo()[:-2]  # the echo of each scan, less its scans-to-come
        period = params.scan_period * (req.interval + 1)
        limit = self.timeout_scans * period
        near = p.near_code(params.model)
        angle_min, step = params.angle(req.start), params.step_angle
        range_min, range_max = params.dmin / 1000.0, params.dmax / 1000.0
        streamed = False
        last = time.monotonic()
        while not self._stop.is_set():
            got = r.next(READ_SLICE_S)
            if got is None:
                if time.monotonic() - last > limit:
                    self.stats.timeouts += 1
                    raise ScanTimeout(f"timeout: no scan for {limit:.2f} s ({self.timeout_scans:g} scan periods)")
                continue
            block, received = got
            try:
                reply = p.parse_reply(block)
            except p.ChecksumError:
                self._bad_checksum()
                continue
            if not reply.echo.startswith(prefix):
                continue  # not ours (a late reply to a command)
            if reply.status != p.SCAN_DATA:
                self.stats.status_errors += 1
                self._hold("status", f"sensor error status {reply.status}: {p.status_text(reply.status)}")
                continue
            try:
                scan = p.decode_scan_reply(reply, req.chars)
            except p.ChecksumError:
                self._bad_checksum()
                continue
            if len(scan.values) != req.values():
                self._bad_checksum(f"{len(scan.values)} values, expected {req.values()}")
                continue
            assert self.sync is not None
            stamp = self.drift.stamp(self.sync.stamp(scan.timestamp, received), received)
            ranges = p.values_to_ranges(scan.values, params, near)
            item = LidarScan(stamp, ranges, angle_min, step, range_min, range_max, period)
            last = time.monotonic()
            with self._lock:
                if len(self._queue) == self._queue.maxlen:
                    self.stats.dropped += 1
                self._queue.append(item)
                self._down = None
            self.stats.scans += 1
            streamed = True
        return streamed

    def _bad_checksum(self, why: str = "") -> None:
        self.stats.checksum_errors += 1
        detail = f" ({why})" if why else ""
        self._hold("checksum", f"bad checksum: {self.stats.checksum_errors} scans skipped{detail}")


def _expect_ok(reply: p.Reply) -> p.Reply:
    if reply.status != p.OK:
        cmd = reply.echo.decode("ascii", "replace")
        raise SetupError(f"{cmd} answered {reply.status}: {p.status_text(reply.status)}")
    return reply


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__

