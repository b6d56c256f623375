"""Mission review: a recorded mission file as the station's robot source, at any time t.

:class:`MissionReplay` loads a mission file once (the CDR payloads of the telemetry, sorted by
their header stamps, which are read straight from the bytes; payloads are decoded only when fed),
and answers the same questions the app asks of :class:`~groundstation.link.RobotLink`:
``snapshot()`` (pose, joints, status as they were at t), ``take_notices()``, ``robot_urdf``, and
``map_view``: the map built from the start to t (a :class:`~groundstation.map_worker.SharedMap`
over a :class:`~groundstation.mapping.mission_map.MissionMap`, the live station's map class).
Its ``send_*`` methods do nothing: there is no robot.

Timeline: ``t`` (mission seconds since the first stamp), ``playing``, ``speed``. Moving forward
feeds the messages between the old and the new t into the current map (``add_message``, then
``insert_ready_scans()`` after every odom, so that where each scan lands does not depend on where
the seeks stopped); moving backward replays a fresh map from the start (or from the last keyframe,
a ``copy.deepcopy`` of the map taken every ``keyframe_s`` of mission time) to t, built aside and
swapped in whole (``map_generation`` counts the swaps, so the scene knows to redraw every chunk).
``seek_seq`` counts the jumps, so the scene knows to redraw the trail.

Threads: ``seek()`` works in the caller's thread; the GUI uses ``request_seek()`` and the play
state, which the replay's own thread applies (the latest request wins, so scrubbing does not
queue rebuilds). The published state is immutable and swapped atomically: the render thread never
waits on a rebuild.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from groundstation.link import Notice, Snapshot
from groundstation.map_worker import SharedMap
from groundstation.mapping.mission_map import MapConfig, MissionMap
from groundstation.recording.reader import MissionFileError, ReadReport, read_messages
from robot_agent.description import RobotDescription
from robot_agent.wire import messages as m
from robot_agent.wire.status import StatusReport

log = logging.getLogger("mirrax.station.review")

REPLAYED = ("odom", "joint_states", "scan_front", "scan_top", "gamma", "status")
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
TICK_S = 0.05
KEYFRAME_S = 5.0  # mission seconds between map snapshots that a backward seek restarts from
KEYFRAME_BYTES = 1 << 30  # no more snapshots past this much map memory in them
RATE_WINDOW_S = 2.0
_STAMP = struct.Struct("<iI")  # after the 4-byte CDR header: std_msgs/Header.stamp (sec, nanosec)


class ReviewError(ValueError):
    """A file that cannot be reviewed (not a mission, or no odometry in it)."""


def _stamp_of(data: bytes) -> float | None:
    if len(data) < 12 or data[1] != 1:  # CDR little endian: 00 01 00 00
        return None
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec + nsec * 1e-9


@dataclass
class _State:
    """Everything fed so far into one map: mutated only under the replay's seek lock (and the map
    under its view's lock too, for the render thread)."""

    view: SharedMap
    cursor: int = 0  # the next message to feed
    pose: tuple[float, float, float] | None = None
    twist: tuple[float, float, float] = (0.0, 0.0, 0.0)
    odom_stamp: float = 0.0
    joints: dict[str, float] = field(default_factory=dict)
    status_index: int | None = None
    last_stamp: float = -math.inf
    track: list[tuple[float, float]] = field(default_factory=list)  # odom x, y fed so far, thinned


def _copy_state(st: _State) -> _State:
    return replace(st, view=SharedMap(st.view.snapshot()), joints=dict(st.joints), track=list(st.track))


class MissionReplay:
    def __init__(self, path: Path | str, desc: RobotDescription, *, map_config: MapConfig | None = None,
                 progress: TextIO | None = sys.stderr, keyframe_s: float = KEYFRAME_S) -> None:
        self.path = Path(path)
        self.desc = desc
        self.map_config = map_config or MapConfig()
        self.keyframe_s = float(keyframe_s)
        self.report = ReadReport(self.path)
        self.decode_errors = 0
        self._notices: list[Notice] = []
        self.load_notices: list[Notice] = []  # shown to every browser on connecting
        self._load(progress)
        self.robot_urdf: str | None = None
        urdf = self.report.attachments.get("robot_description.urdf")
        if urdf:
            self.robot_urdf = urdf.decode(errors="replace")
        self._seek_lock = threading.Lock()
        self._pub_lock = threading.Lock()
        self._state = self._fresh_state()
        self.map_generation = 0
        self.seek_seq = 0
        self.playing = False
        self.speed = 1.0
        self._t = 0.0
        self._status_cache: tuple[int, StatusReport] | None = None
        self._snap = Snapshot()
        self._pending: float | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_rebuild_s = 0.0
        self._keyframes: dict[int, _State] = {}  # keyframe number -> state right after an odom drain
        self._keyframe_bytes = 0
        self.seek(0.0)

    # -- loading --------------------------------------------------------------------------------

    def _load(self, progress: TextIO | None) -> None:
        size = max(1, os.path.getsize(self.path)) if self.path.exists() else 1
        stamps: list[float] = []
        topics: list[int] = []
        data: list[bytes] = []
        names = list(REPLAYED)
        index = {n: i for i, n in enumerate(names)}
        self.msgtypes: dict[int, str] = {}
        checked: set[int] = set()
        t0 = time.monotonic()
        shown = t0
        payload = 0
        for rec in read_messages(self.path, self.report):
            name = rec.topic.rsplit("/", 1)[-1]
            i = index.get(name)
            if i is None:
                continue
            stamp = _stamp_of(rec.data)
            if i not in checked:  # the first of each topic: the stamp read from the bytes is its header's
                try:
                    msg = m.decode(rec.data, rec.msgtype)
                    stamp = m.header_stamp_s(msg)
                except (m.WireError, AttributeError):
                    self.decode_errors += 1
                    continue
                checked.add(i)
                self.msgtypes[i] = rec.msgtype
            if stamp is None:
                self.decode_errors += 1
                continue
            stamps.append(stamp)
            topics.append(i)
            data.append(rec.data)
            payload += len(rec.data)
            now = time.monotonic()
            if progress is not None and now - shown > 0.5:
                shown = now
                print(f"\rloading {self.path.name}: {self.report.messages:,} messages "
                      f"({min(payload, size) / 1e6:.0f} MB of payload)", end="", file=progress, flush=True)
        if progress is not None and shown > t0:
            print(file=progress)
        order = np.argsort(np.asarray(stamps, dtype=np.float64), kind="stable")
        self._stamps = np.asarray(stamps, dtype=np.float64)[order]
        self._topics = np.asarray(topics, dtype=np.int8)[order]
        self._data = [data[k] for k in order]
        self._names = names
        odom = self._stamps[self._topics == index["odom"]]
        if len(odom) == 0:
            raise ReviewError(f"{self.path}: no odometry in the file ({self.report.messages} messages): "
                              "nothing to review")
        self.start_stamp = float(odom[0])  # t = 0 at the first pose: the robot is drawn from the start
        self.end_stamp = float(self._stamps[-1])
        self.duration = self.end_stamp - self.start_stamp
        self._topic_stamps = {n: self._stamps[self._topics == i] for i, n in enumerate(names)}
        self.load_s = time.monotonic() - t0
        if not self.report.complete:
            where = self.report.error or "no end record"
            body = (f"The file ends early ({where}): the review stops at {self.duration:.1f} s, "
                    f"the last complete data ({self.report.messages:,} messages read).")
            self.load_notices.append(Notice("warning", "Recording truncated", body))
        log.info("%s: %d telemetry messages, %.1f s, loaded in %.2f s", self.path, len(self._data),
                 self.duration, self.load_s)

    # -- the timeline ---------------------------------------------------------------------------

    @property
    def t(self) -> float:
        return self._t

    def view(self) -> tuple[float, Snapshot]:
        """(t, the snapshot at t), consistent with each other."""
        with self._pub_lock:
            return self._t, self._snap

    @property
    def map_view(self) -> SharedMap:
        """The map at t, for the render thread (replaced whole by a backward seek: map_generation)."""
        return self._state.view

    def _fresh_state(self) -> _State:
        return _State(SharedMap(MissionMap(self.desc, self.map_config)))

    def seek(self, t: float) -> None:
        """Show the mission as it was at ``t`` (seconds from the start), in the caller's thread."""
        with self._seek_lock:
            self._seek(t, jump=True)

    def request_seek(self, t: float) -> None:
        """Seek from the replay's thread (GUI callbacks): only the latest request is applied."""
        self._pending = float(t)
        self.playing = False
        self._wake.set()

    def play(self) -> None:
        if self._t >= self.duration:
            self.request_seek(0.0)
        self.playing = True
        self._wake.set()

    def pause(self) -> None:
        self.playing = False

    def set_speed(self, speed: float) -> None:
        self.speed = float(min(max(speed, SPEEDS[0]), SPEEDS[-1]))

    def _seek(self, t: float, *, jump: bool) -> None:
        t = float(min(max(t, 0.0), self.duration))
        target = self.start_stamp + t
        st = self._state
        if st.cursor > 0 and target < self._stamps[st.cursor - 1]:
            t_start = time.perf_counter()
            n = int((target - self.start_stamp) // self.keyframe_s)
            keys = [k for k in self._keyframes if k <= n and self._keyframes[k].last_stamp <= target]
            fresh = _copy_state(self._keyframes[max(keys)]) if keys else self._fresh_state()
            self._feed(fresh, target)
            self.last_rebuild_s = time.perf_counter() - t_start
            log.info("rebuilt the map to t = %.2f s in %.2f s", t, self.last_rebuild_s)
            self._state = fresh
            self.map_generation += 1
        else:
            self._feed(st, target, notices=not jump)
        if jump:
            self.seek_seq += 1
        self._publish(t)

    def _feed(self, st: _State, target: float, *, notices: bool = False) -> None:
        stamps, topics, data, names = self._stamps, self._topics, self._data, self._names
        end = int(np.searchsorted(stamps, target, side="right"))
        view, mission_map = st.view, st.view.map
        for k in range(st.cursor, end):
            name = names[topics[k]]
            if name == "status":
                if notices and st.status_index is not None:
                    self._status_notices(st.status_index, k)
                st.status_index = k
                continue
            try:
                msg = m.decode(data[k], self.msgtypes[int(topics[k])])
            except m.WireError as exc:
                self.decode_errors += 1
                log.debug("%s", exc)
                continue
            with view.lock:
                mission_map.add_message(name, msg)
                if name == "odom":  # a new pose: scans up to it can be placed
                    mission_map.insert_ready_scans()
            if name == "odom":
                st.pose = m.odometry_to_pose2d(msg)
                st.twist = m.odometry_to_twist(msg)
                st.odom_stamp = float(stamps[k])
                x, y = st.pose[0], st.pose[1]
                if not st.track or math.hypot(x - st.track[-1][0], y - st.track[-1][1]) >= 0.02:
                    st.track.append((x, y))
                n = int((stamps[k] - self.start_stamp) // self.keyframe_s)
                if n > 0 and n not in self._keyframes and self._keyframe_bytes < KEYFRAME_BYTES:
                    st.cursor = k + 1
                    st.last_stamp = float(stamps[k])
                    self._keyframes[n] = _copy_state(st)
                    self._keyframe_bytes += int(mission_map.voxels.memory_bytes())
            elif name == "joint_states":
                st.joints = {**st.joints, **m.joint_positions(msg)}
        if end > st.cursor:
            st.last_stamp = float(stamps[end - 1])
        st.cursor = max(st.cursor, end)
        with view.lock:  # scans waiting on the joints; those newer than the last odom wait for their pose
            mission_map.insert_ready_scans()

    def _status_notices(self, prev: int, k: int) -> None:
        """While playing: a command refusal or a new fault shows as it did live."""
        before = self._status(prev)
        view = self._status(k)
        if before is None or view is None:
            return
        if view.outcome_seq != before.outcome_seq and view.last_outcome.startswith("refused"):
            self._notices.append(Notice("refusal", f"{view.last_command} refused (recorded)", view.last_outcome))
        for fault in sorted(set(view.faults) - set(before.faults)):
            self._notices.append(Notice("fault", "Robot fault (recorded)", fault))

    def _status(self, k: int) -> StatusReport | None:
        cache = self._status_cache
        if cache is not None and cache[0] == k:
            return cache[1]
        try:
            view = StatusReport.from_msg(m.decode(self._data[k], self.msgtypes[int(self._topics[k])]))
        except m.WireError:
            return None
        self._status_cache = (k, view)
        return view

    def _publish(self, t: float) -> None:
        st = self._state
        target = self.start_stamp + t
        status = self._status(st.status_index) if st.status_index is not None else None
        rates = {}
        for n, s in self._topic_stamps.items():
            lo = np.searchsorted(s, target - RATE_WINDOW_S, side="right")
            hi = np.searchsorted(s, target, side="right")
            rates[n] = float(hi - lo) / RATE_WINDOW_S
        snap = Snapshot(pose=st.pose, twist=st.twist, odom_stamp=st.odom_stamp, joints=dict(st.joints),
                        status=status, age_s=max(0.0, target - st.last_stamp), rates_hz=rates)
        with self._pub_lock:
            self._t, self._snap = t, snap

    # -- the RobotLink interface the app uses ---------------------------------------------------

    def snapshot(self) -> Snapshot:
        with self._pub_lock:
            return self._snap

    def track_xy(self) -> list[tuple[float, float]]:
        """The odom positions up to t (thinned to 2 cm steps), for the trail."""
        return list(self._state.track)

    def take_notices(self) -> list[Notice]:
        out, self._notices = self._notices, []
        return out

    def on_status(self, listener) -> None:
        pass  # recorded statuses are history: nothing to react to

    def _no_robot(self, *_a, **_k) -> None:
        log.debug("review mode: no robot to command")

    send_twist = send_legs = send_arm = send_estop = send_mode = send_scan = send_goal = _no_robot

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="review-clock", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            self._wake.wait(TICK_S)
            self._wake.clear()
            now = time.monotonic()
            dt, last = now - last, now
            try:
                pending, self._pending = self._pending, None
                with self._seek_lock:
                    if pending is not None:
                        self._seek(pending, jump=True)
                        last = time.monotonic()  # the time the seek took is not played
                    elif self.playing:
                        dt = min(dt, 0.5)
                        t = min(self._t + dt * self.speed, self.duration)
                        self._seek(t, jump=False)
                        if t >= self.duration:
                            self.playing = False  # after the seek: who sees it stopped sees the end
                    self._state.view.update_estimate(now)  # when due (estimate_period_s, new readings)
            except Exception:  # noqa: BLE001 - the review must keep running
                log.exception("review step failed")


def open_replay(path: Path | str, desc: RobotDescription, **kw: Any) -> MissionReplay:
    """Load a mission for review; one-line errors (ReviewError) for files that cannot be reviewed."""
    path = Path(path)
    if not path.exists():
        raise ReviewError(f"{path}: no such file")
    if path.is_dir():
        raise ReviewError(f"{path}: is a directory, not a mission file")
    try:
        return MissionReplay(path, desc, **kw)
    except MissionFileError as exc:
        raise ReviewError(str(exc)) from None
    except OSError as exc:
        raise ReviewError(f"{path}: cannot read: {exc.strerror or exc}") from None


__all__ = ["MissionReplay", "ReviewError", "SPEEDS", "open_replay"]
