"""Mission review: a recorded mission (one file, or the parts a rotated recording split it into)
as the station's robot source, at any time t.

:class:`MissionReplay` takes a mission file, any of its parts, or a folder holding one mission
(:mod:`groundstation.review_files` finds the parts), and answers the same questions the app asks
of :class:`~groundstation.link.RobotLink`: ``snapshot()`` (pose, joints, status as they were at
t), ``take_notices()``, ``robot_urdf``, and ``map_view``: the map built from the start to t (a
:class:`~groundstation.map_worker.SharedMap` over a
:class:`~groundstation.mapping.mission_map.MissionMap`, the live station's map class). Its
``send_*`` methods do nothing: there is no robot.

Loading, once (progress through ``progress(stage, done, total)``):

1. *reading*: every part in order; the telemetry payloads go to a
   :class:`~groundstation.review_index.PayloadStore` (compressed, on disk), their header stamps
   (read straight from the bytes) and topics to arrays, then sorted by stamp: the parts make one
   timeline. A part missing between others, or cut short, is said in ``load_notices``.
2. *indexing*: the whole mission fed once into a map, with a
   :class:`~groundstation.review_index.MapSnapshots` snapshot every ``snapshot_s`` of mission time
   (memory bounded by ``snapshot_budget_bytes``: see that module).

Timeline: ``t`` (mission seconds since the first pose), ``playing``, ``speed``. Playing feeds the
messages between the old and the new t into the current map (``add_message``, then
``insert_ready_scans()`` after every odom, so that where each scan lands does not depend on where
the seeks stopped). A seek, forward or back, restores the latest snapshot at or before its target
(unless it is not :data:`FEED_ON_S` ahead of what is fed already: then it feeds on) and feeds from
there; a restored map is swapped in whole (``map_generation`` counts the swaps, so the scene
knows to redraw every chunk). ``seek_seq`` counts the jumps, so the scene knows to redraw the trail.

Memory: the payloads wait on disk; in memory stay about 40 bytes of index per message (25 MB for
a full-rate hour), the snapshots (at most ``snapshot_budget_bytes``, 256 MB by default: a full-rate
hour in the simulated cell takes 200 MB of them), one copy of the gamma readings and of the trail
(about 15 MB an hour), and the map at t (itself bounded by ``MapConfig.max_voxels``).

Threads: ``seek()`` works in the caller's thread; the GUI uses ``request_seek()`` and the play
state, which the replay's own thread applies (the latest request wins, so scrubbing does not
queue rebuilds). The published state is immutable and swapped atomically: the render thread never
waits on a rebuild.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.link import Notice, Snapshot
from groundstation.map_worker import SharedMap
from groundstation.mapping.mission_map import MapConfig, MissionMap
from groundstation.recording.reader import MissionFileError, ReadReport, read_messages
from groundstation.review_files import MissionFiles, ReviewError, find_mission
from groundstation.review_index import SNAPSHOT_BUDGET_BYTES, SNAPSHOT_S, MapSnapshot, MapSnapshots, PayloadStore
from robot_agent.description import RobotDescription
from robot_agent.wire import messages as m
from robot_agent.wire.status import StatusReport

log = logging.getLogger("mirrax.station.review")

REPLAYED = ("odom", "joint_states", "scan_front", "scan_top", "gamma", "status")
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
TICK_S = 0.05
FEED_ON_S = 1.0  # a forward seek feeds on unless a snapshot saves more mission time than this
RATE_WINDOW_S = 2.0
PROGRESS_MESSAGES = 5000  # reading: progress every this many messages
PROGRESS_S = 1.0  # indexing: progress every this much mission time
_STAMP = struct.Struct("<iI")  # after the 4-byte CDR header: std_msgs/Header.stamp (sec, nanosec)

# progress(stage, done, total): stage "reading" (messages; total None) or "indexing" (mission s).
Progress = Callable[[str, float, float | None], None]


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


@dataclass(frozen=True, slots=True)
class _ReplayState:
    """What a map snapshot keeps of :class:`_State` besides the map (the trail by its length)."""

    pose: tuple[float, float, float] | None
    twist: tuple[float, float, float]
    odom_stamp: float
    joints: dict[str, float]
    status_index: int | None
    last_stamp: float
    trail: int


@dataclass(frozen=True, slots=True)
class PartSpan:
    path: Path
    number: int
    first_t: float  # mission t of its first and last replayed message (nan: none)
    last_t: float


class MissionReplay:
    def __init__(self, path: Path | str, desc: RobotDescription, *, map_config: MapConfig | None = None,
                 progress: Progress | None = None, snapshot_s: float = SNAPSHOT_S,
                 snapshot_budget_bytes: int = SNAPSHOT_BUDGET_BYTES,
                 mission: MissionFiles | None = None, site: Any | None = None) -> None:
        """``site``: the site model the gamma estimate attenuates through (None: free space)."""
        self.site = site
        self.mission = mission or find_mission(path)
        self.parts = self.mission.paths
        self.path = self.parts[0]  # the first part present: what the status line names
        self.desc = desc
        self.map_config = map_config or MapConfig()
        self.reports: list[ReadReport] = []
        self.decode_errors = 0
        self._notices: list[Notice] = []
        self.load_notices: list[Notice] = []  # shown to every browser on connecting
        self._store = PayloadStore()
        t0 = time.monotonic()
        try:
            self._read(progress)
            self.read_s = time.monotonic() - t0
            self._index(progress, snapshot_s, snapshot_budget_bytes)
        except BaseException:
            self._store.close()
            raise
        self.load_s = time.monotonic() - t0
        self.report = self.reports[0]  # the first part's; ``reports`` has every part's
        self.robot_urdf: str | None = None
        urdf = next((r.attachments["robot_description.urdf"] for r in self.reports
                     if r.attachments.get("robot_description.urdf")), None)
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
        self.last_rebuild_s = 0.0  # the last seek that restored a snapshot: restore and feed
        self.last_seek_s = 0.0  # the last seek, whatever it did
        self.seek(0.0)
        log.info("%s: %d parts, %d telemetry messages, %.1f s; read in %.1f s, indexed in %.1f s "
                 "(%d snapshots, %.0f MB)", self.mission.name, len(self.parts), len(self._stamps), self.duration,
                 self.read_s, self.load_s - self.read_s, len(self.snapshots.snapshots), self.snapshots.nbytes / 1e6)

    # -- loading --------------------------------------------------------------------------------

    @property
    def messages(self) -> int:
        """Messages read from every part (all topics)."""
        return sum(r.messages for r in self.reports)

    @property
    def complete(self) -> bool:
        """Every part there and finished by its writer."""
        return not self.mission.missing and all(r.complete for r in self.reports)

    def _read(self, progress: Progress | None) -> None:
        stamps = array("d")
        topics = array("b")
        names = list(REPLAYED)
        index = {n: i for i, n in enumerate(names)}
        self.msgtypes: dict[int, str] = {}
        checked: set[int] = set()
        spans: list[tuple[int, float, float]] = []  # (part number, first stamp, last stamp)
        read = 0
        for part in self.mission.parts:
            report = ReadReport(part.path)
            self.reports.append(report)
            first, last = math.inf, -math.inf
            try:
                for rec in read_messages(part.path, report):
                    read += 1
                    if progress is not None and read % PROGRESS_MESSAGES == 0:
                        progress("reading", read, None)
                    i = index.get(rec.topic.rsplit("/", 1)[-1])
                    if i is None:
                        continue
                    stamp = _stamp_of(rec.data)
                    if i not in checked:  # the first of each topic: the stamp read from the bytes is its header's
                        try:
                            stamp = m.header_stamp_s(m.decode(rec.data, rec.msgtype))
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
                    self._store.append(rec.data)
                    first, last = min(first, stamp), max(last, stamp)
            except (MissionFileError, OSError) as exc:  # changed or gone since it was found: go on without it
                report.error = str(exc).splitlines()[0]
            spans.append((part.number, first, last))
        if progress is not None:
            progress("reading", read, None)
        self._store.finish()
        stamp_array = np.frombuffer(stamps, dtype=np.float64) if stamps else np.zeros(0)
        order = np.argsort(stamp_array, kind="stable")
        self._stamps = stamp_array[order]
        self._topics = np.frombuffer(topics, dtype=np.int8)[order] if topics else np.zeros(0, np.int8)
        self._payload_at = order  # stamp order -> store number
        self._names = names
        odom = self._stamps[self._topics == index["odom"]]
        if len(odom) == 0:
            raise ReviewError(f"{self.path}: no odometry in the mission ({self.messages} messages in "
                              f"{len(self.parts)} file{'s' if len(self.parts) > 1 else ''}): nothing to review")
        self.start_stamp = float(odom[0])  # t = 0 at the first pose: the robot is drawn from the start
        self.end_stamp = float(self._stamps[-1])
        self.duration = self.end_stamp - self.start_stamp
        self._topic_stamps = {n: self._stamps[self._topics == i] for i, n in enumerate(names)}
        self.part_spans = [PartSpan(p.path, n, a - self.start_stamp, b - self.start_stamp) if a <= b
                           else PartSpan(p.path, n, math.nan, math.nan)
                           for p, (n, a, b) in zip(self.mission.parts, spans)]
        self._load_notices()

    def _load_notices(self) -> None:
        last = len(self.reports) - 1
        for k, (report, span) in enumerate(zip(self.reports, self.part_spans)):
            if report.complete:
                continue
            where = report.error or "no end record"
            if math.isnan(span.last_t):
                stops = "no telemetry could be read from it"
            elif k == last:
                stops = f"the review stops at {self.duration:.1f} s, the last data read"
            else:
                stops = f"its data ends at t = {span.last_t:.1f} s and the next part's goes on"
            self.load_notices.append(Notice("warning", "Recording truncated",
                                            f"{span.path.name} ends early or is damaged ({where}): {stops} "
                                            f"({report.messages:,} messages read from it)."))
        name, present = self.mission.name, {s.number: s for s in self.part_spans}
        runs: list[list[int]] = []
        for n in self.mission.missing:
            if runs and runs[-1][-1] == n - 1:
                runs[-1].append(n)
            else:
                runs.append([n])
        for run in runs:
            files = ", ".join(f"{name}.mcap" if n == 1 else f"{name}-{n:03d}.mcap" for n in run)
            label = f"Part {run[0]}" if len(run) == 1 else f"Parts {run[0]}-{run[-1]}"
            before, after = present.get(run[0] - 1), present.get(run[-1] + 1)
            if before is None:
                gap = f"the review starts with part {run[-1] + 1}"
            else:
                gap = (f"no data from t = {before.last_t:.1f} s to {after.first_t:.1f} s; the review goes on after it"
                       if after is not None else "the review goes on after it")
            self.load_notices.append(Notice("warning", f"{label} of the mission missing", f"{files} not found: {gap}."))
        if self.mission.left_out:
            self.load_notices.append(Notice("info", "Files left out", "; ".join(self.mission.left_out)))

    def _index(self, progress: Progress | None, snapshot_s: float, budget_bytes: int) -> None:
        """Feed the whole mission once, snapshotting the map as it goes (see the module doc)."""
        st = self._fresh_state()
        self.snapshots = MapSnapshots(st.view.map, interval_s=snapshot_s, budget_bytes=budget_bytes)
        self._feed(st, len(self._stamps), building=progress or (lambda *_: None))
        self.snapshots.finish()
        self._trail = st.track  # the whole trail: a snapshot keeps its length only
        if progress is not None:
            progress("indexing", self.duration, self.duration)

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
        """The map at t, for the render thread (replaced whole by a restoring seek: map_generation)."""
        return self._state.view

    def _fresh_state(self) -> _State:
        return _State(SharedMap(MissionMap(self.desc, self.map_config, self.site)))

    def _restored_state(self, snap: MapSnapshot) -> _State:
        rs: _ReplayState = snap.replay_state
        return _State(SharedMap(self.snapshots.restore(snap)), cursor=snap.cursor, pose=rs.pose, twist=rs.twist,
                      odom_stamp=rs.odom_stamp, joints=dict(rs.joints), status_index=rs.status_index,
                      last_stamp=rs.last_stamp, track=self._trail[:rs.trail])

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
        t_start = time.perf_counter()
        t = float(min(max(t, 0.0), self.duration))
        target = self.start_stamp + t
        end = int(np.searchsorted(self._stamps, target, side="right"))
        st = self._state
        back = st.cursor > end  # fed past the target: start again from before it
        snap = self.snapshots.at_or_before(target) if jump or back else None
        ahead = snap is not None and snap.cursor > st.cursor and snap.stamp - st.last_stamp > FEED_ON_S
        if back or ahead:
            fresh = self._restored_state(snap) if snap is not None else self._fresh_state()
            self._feed(fresh, end)
            self.last_rebuild_s = time.perf_counter() - t_start
            log.info("map restored to t = %.2f s in %.2f s", t, self.last_rebuild_s)
            self._state = fresh
            self.map_generation += 1
        else:
            self._feed(st, end, notices=not jump)
        if jump:
            self.seek_seq += 1
        self._publish(t)
        self.last_seek_s = time.perf_counter() - t_start

    def _payload(self, k: int) -> bytes:
        return self._store.get(int(self._payload_at[k]))

    def _feed(self, st: _State, end: int, *, notices: bool = False, building: Progress | None = None) -> None:
        """Feed messages ``st.cursor`` to ``end`` (stamp order); ``building``: the load-time index
        pass, which snapshots as it goes and reports progress there."""
        stamps, topics, names = self._stamps, self._topics, self._names
        view, mission_map = st.view, st.view.map
        snaps, shown = self.snapshots, -math.inf
        for k in range(st.cursor, end):
            name = names[topics[k]]
            if name == "status":
                if notices and st.status_index is not None:
                    self._status_notices(st.status_index, k)
                st.status_index = k
                continue
            try:
                msg = m.decode(self._payload(k), self.msgtypes[int(topics[k])])
                with view.lock:
                    mission_map.add_message(name, msg)
                    if name == "odom":  # a new pose: scans up to it can be placed
                        mission_map.insert_ready_scans()
            except (m.WireError, ValueError) as exc:  # undecodable, or a reading the map refuses
                self.decode_errors += 1
                log.debug("%s", exc)
                continue
            if name == "odom":
                stamp = float(stamps[k])
                st.pose = m.odometry_to_pose2d(msg)
                st.twist = m.odometry_to_twist(msg)
                st.odom_stamp = stamp
                x, y = st.pose[0], st.pose[1]
                if not st.track or math.hypot(x - st.track[-1][0], y - st.track[-1][1]) >= 0.02:
                    st.track.append((x, y))
                if building is not None:
                    st.cursor, st.last_stamp = k + 1, stamp
                    if snaps.due(stamp, self.start_stamp):
                        snaps.take(stamp, k + 1, self._replay_state(st))
                    if stamp - shown >= PROGRESS_S:
                        shown = stamp
                        building("indexing", stamp - self.start_stamp, self.duration)
            elif name == "joint_states":
                st.joints = {**st.joints, **m.joint_positions(msg)}
            elif name == "gamma" and building is not None:
                snaps.gamma_added()
        if end > st.cursor:
            st.last_stamp = float(stamps[end - 1])
        st.cursor = max(st.cursor, end)
        with view.lock:  # scans waiting on the joints; those newer than the last odom wait for their pose
            mission_map.insert_ready_scans()

    @staticmethod
    def _replay_state(st: _State) -> _ReplayState:
        return _ReplayState(st.pose, st.twist, st.odom_stamp, dict(st.joints), st.status_index, st.last_stamp,
                            len(st.track))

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
            view = StatusReport.from_msg(m.decode(self._payload(k), self.msgtypes[int(self._topics[k])]))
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
        self._store.close()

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
    """Load a mission (a file, any of its parts, or its folder) for review; one-line errors
    (ReviewError) for what cannot be reviewed."""
    path = Path(path)
    try:
        return MissionReplay(path, desc, mission=find_mission(path), **kw)
    except MissionFileError as exc:
        raise ReviewError(str(exc).splitlines()[0]) from None
    except OSError as exc:
        raise ReviewError(f"{path}: cannot read: {exc.strerror or exc}") from None


__all__ = ["MissionReplay", "PartSpan", "Progress", "ReviewError", "SPEEDS", "open_replay"]
