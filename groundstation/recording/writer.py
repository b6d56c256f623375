"""Mission recording: every message of the robot's namespace into MCAP, ROS 2 profile.

Files open in the ROS 2 tooling: profile ``ros2``, one ``ros2msg`` schema per message type (the
definition text with its dependencies), ``cdr`` message encoding, zstd chunks, topics named
``/<ns>/<topic>``. Mission metadata goes in a ``mission`` metadata record at the start and a
``mission_end`` record at the end; the URDF and the robot description travel as attachments.
Each file, rotated parts too, then opens with the latched topics as messages, where ROS 2 viewers
look for them: ``robot_description`` (the mission's URDF) and ``tf_static`` (its fixed joints),
on channels whose ``offered_qos_profiles`` say transient-local as rosbag2 writes it.

Crash safety: the open chunk is closed, written and fsynced at least every ``flush_interval_s``
(1 s), so a writer killed at any moment leaves a file readable up to its last complete chunk;
:func:`groundstation.recording.reader.repair` finishes such a file. Rotation by size or time
closes the file properly and continues in the next one of the mission.

Faults: a file that cannot be opened raises :class:`RecordingError` (one line, naming the file);
an existing ``--out`` is refused, never overwritten. A write that fails later (disk full) stops
the recording, keeps what is on disk, and is reported in :meth:`MissionRecorder.health` rather
than raised into the caller's thread; ``close`` never raises or hangs.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from robot_agent.model.tf_tree import fixed_transforms, joint_tree_from_urdf
from robot_agent.wire import messages as m
from robot_agent.wire.keys import TOPICS
from robot_agent.wire.messages import msg_definition

log = logging.getLogger("mirrax.record")

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
CHUNK_BYTES = 4 * 1024 * 1024  # upper bound; the time-based flush usually closes chunks first


@dataclass(frozen=True, slots=True)
class MissionMetadata:
    robot: str
    operator: str = ""
    site: str = ""
    namespace: str = "mirrax"
    started: str = field(default_factory=lambda: dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    robot_description: str = ""  # URDF
    description_toml: str = ""

    def record(self) -> dict[str, str]:
        return {"robot": self.robot, "operator": self.operator, "site": self.site,
                "namespace": self.namespace, "start": self.started}


class RecordingError(OSError):
    """The mission file cannot be written (a one-line reason naming the file)."""


@dataclass(frozen=True, slots=True)
class RecordingHealth:
    """What the operator is shown of a recording: where it goes, how it is going, what failed."""

    path: Path
    bytes_written: int
    messages: int
    rate_hz: float  # messages per second over the last few seconds
    last_flush_age_s: float  # since the last chunk reached the disk (fsync)
    error: str | None  # set once writing failed: nothing after it is recorded
    lost: int  # messages that arrived after the error


def _reason(path: Path, exc: OSError) -> str:
    return f"{path}: {exc.strerror or type(exc).__name__}"


def check_destination(out: Path, *, directory: bool) -> None:
    """Raise :class:`RecordingError` (one line) now if a recorder for ``out`` could not write
    there: tools check before they wait for the robot, not minutes later. Creates the folder."""
    if not directory and out.exists():
        raise RecordingError(f"{out}: exists; choose another --out (a mission is never overwritten)")
    folder = out if directory else out.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        raise RecordingError(_reason(folder, exc)) from None


def ros_topic(ns: str, topic: str) -> str:
    return f"/{ns}/{topic}"


def offered_qos_profiles(latched: bool) -> str:
    """rosbag2's channel metadata, its format version 9 (what it assumes of a file without its own
    metadata record): one reliable publisher; transient-local keeping the last message for a
    latched topic (robot_state_publisher's offer), volatile otherwise. Durations 0: unspecified."""
    durability, depth = ("transient_local", 1) if latched else ("volatile", 10)
    unspecified = "\n    sec: 0\n    nsec: 0"
    return (f"- history: keep_last\n  depth: {depth}\n  reliability: reliable\n  durability: {durability}\n"
            f"  deadline:{unspecified}\n  lifespan:{unspecified}\n  liveliness: automatic\n"
            f"  liveliness_lease_duration:{unspecified}\n  avoid_ros_namespace_conventions: false\n")


def latched_messages(urdf: str, stamp_ns: int) -> list[tuple[str, bytes]]:
    """(topic, CDR) of robot_description and tf_static from the mission's URDF; none without one."""
    if not urdf:
        return []
    out = [("robot_description", m.encode(m.string_msg(urdf)))]
    try:
        joints = fixed_transforms(joint_tree_from_urdf(urdf))
    except ValueError as exc:  # the URDF still goes in; a viewer says what it cannot read
        log.warning("no tf_static from the mission's URDF: %s", exc)
        return out
    stamp = stamp_ns / 1e9
    out.append(("tf_static", m.encode(m.tf_message(
        m.transform_stamped(stamp, j.parent, j.child, j.translation, m.quaternion(*j.rotation_xyzw))
        for j in joints))))
    return out


class _File:
    """One open MCAP file of a mission."""

    def __init__(self, path: Path, meta: MissionMetadata, part: int, heard: dict[str, bytes] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        """``heard``: the newest payload of each latched topic the robot sent, which a new part
        opens with in place of the mission's own (a recording begun before the robot had none).
        ``clock_ns``: the mission's clock, which stamps those opening messages."""
        self.path = path
        self.stream = path.open("wb")
        self.writer = Writer(self.stream, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="mirrax")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.opened = time.monotonic()
        self.messages = 0
        self.writer.add_metadata("mission", {**meta.record(), "part": str(part)})
        now = clock_ns()
        for name, media, text in (("robot_description.urdf", "application/xml", meta.robot_description),
                                  ("mirrax.toml", "application/toml", meta.description_toml)):
            if text:
                self.writer.add_attachment(now, now, name, media, text.encode())
        for topic, payload in {**dict(latched_messages(meta.robot_description, now)), **(heard or {})}.items():
            self.writer.add_message(self.channel(meta.namespace, topic, TOPICS[topic].msgtype), now, payload, now,
                                    sequence=self.messages)
            self.messages += 1
        self.writer.flush()

    def channel(self, ns: str, topic: str, msgtype: str) -> int:
        key = ros_topic(ns, topic)
        cid = self.channels.get(key)
        if cid is None:
            sid = self.schemas.get(msgtype)
            if sid is None:
                sid = self.writer.register_schema(msgtype, SCHEMA_ENCODING, msg_definition(msgtype).encode())
                self.schemas[msgtype] = sid
            metadata = {"offered_qos_profiles": offered_qos_profiles(TOPICS[topic].latched)}
            cid = self.writer.register_channel(key, MESSAGE_ENCODING, sid, metadata)
            self.channels[key] = cid
        return cid

    def size(self) -> int:
        return self.stream.tell()

    def flush(self) -> None:
        """Close the open chunk and put it on the disk (fsync: a power cut keeps it too)."""
        self.writer.flush()
        self.stream.flush()
        os.fsync(self.stream.fileno())

    def close(self, end: dict[str, str]) -> None:
        try:
            self.writer.add_metadata("mission_end", end)
            self.writer.finish()
            self.stream.flush()
            os.fsync(self.stream.fileno())
        finally:
            self.stream.close()

    def abandon(self) -> None:
        """Let go of a file that can no longer be written (its complete chunks stay readable)."""
        try:
            self.stream.close()
        except OSError:
            pass  # the buffered tail cannot reach a full disk either


class MissionRecorder:
    """Thread-safe MCAP writer for one mission; ``write`` raw CDR payloads as they arrive.

    ``out`` is a file path (``mirrax record --out FILE``) or, with ``directory=True``, a folder
    in which a new file is made per mission (``mission-<UTC time>.mcap``; rotated parts get
    ``-002``, ``-003``...). ``clock_ns`` is the mission's clock: it stamps the messages each part
    opens with and any message written without a time (the wall clock live; a simulated mission
    passes its own, so the file keeps one clock).
    """

    def __init__(
        self,
        out: Path,
        meta: MissionMetadata,
        *,
        directory: bool = False,
        flush_interval_s: float = 1.0,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        if flush_interval_s <= 0 or flush_interval_s > 1.0:
            raise ValueError(f"flush interval must be in (0, 1] s (crash safety), got {flush_interval_s}")
        for name, v in (("rotate size", rotate_bytes), ("rotate time", rotate_s)):
            if v is not None and v <= 0:
                raise ValueError(f"{name} must be positive, got {v}")
        self.meta = meta
        self.flush_interval_s = flush_interval_s
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.clock_ns = clock_ns
        stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        if directory:
            try:
                out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RecordingError(_reason(out, exc)) from None
            self._base = out / f"mission-{stamp}"
            n = 1
            while self._base.with_suffix(".mcap").exists():  # a mission already begun this second
                n += 1
                self._base = out / f"mission-{stamp}-{chr(ord('a') + n - 2)}"
        else:
            try:
                out.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RecordingError(_reason(out.parent, exc)) from None
            self._base = out.with_suffix("")
        self._single = out if not directory else None
        if self._single is not None and self._single.exists():
            check_destination(self._single, directory=False)  # raises: exists
        self._lock = threading.Lock()
        self._part = 1
        self.paths: list[Path] = []
        self.messages = 0
        self.dropped_unknown = 0
        self.error: str | None = None
        self.lost = 0
        self._closed_bytes = 0  # of the parts already closed
        self._last_flush = time.monotonic()
        self._recent: deque[tuple[float, int]] = deque(maxlen=16)  # (monotonic, messages) at flushes
        self._heard_latched: dict[str, bytes] = {}  # the robot's newest robot_description, tf_static
        self._file = self._open()
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mirrax-record-flush", daemon=True)
        self._flusher.start()

    def _path(self) -> Path:
        if self._part == 1:
            return self._single or self._base.with_suffix(".mcap")
        return self._base.with_name(f"{self._base.name}-{self._part:03d}.mcap")

    def _open(self) -> _File:
        path = self._path()
        if path.exists() and path != self._single:  # two missions begun in the same second
            raise RecordingError(f"{path}: exists; a mission is never overwritten")
        try:
            f = _File(path, self.meta, self._part, self._heard_latched, self.clock_ns)
        except OSError as exc:
            raise RecordingError(_reason(path, exc)) from None
        self.paths.append(path)
        self.messages += f.messages  # its latched topics
        log.info("recording to %s", path)
        return f

    @property
    def path(self) -> Path:
        return self._file.path

    def write(self, topic: str, payload: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        """Record one message of ``topic`` (a name of the wire key table) with its raw CDR bytes."""
        t = TOPICS.get(topic)
        if t is None:
            self.dropped_unknown += 1
            return
        now = log_time_ns if log_time_ns is not None else self.clock_ns()
        with self._lock:
            if self.error is not None:
                self.lost += 1
                return
            if self._file is None:
                return
            try:
                self._maybe_rotate()
                f = self._file
                f.writer.add_message(f.channel(self.meta.namespace, topic, t.msgtype), now, payload,
                                     publish_time_ns if publish_time_ns is not None else now, sequence=f.messages)
            except OSError as exc:
                self._fail(exc)
                self.lost += 1
                return
            f.messages += 1
            self.messages += 1
            if t.latched:
                self._heard_latched[topic] = payload

    def _fail(self, exc: OSError) -> None:
        """Writing failed (disk full, a removed drive): stop writing, keep what is on disk, say why."""
        path = self._file.path if self._file is not None else self._path()
        self.error = str(exc) if isinstance(exc, RecordingError) else _reason(path, exc)
        log.error("recording stopped: %s", self.error)
        if self._file is not None:
            self._file.abandon()
            self._file = None

    def _maybe_rotate(self) -> None:
        f = self._file
        too_big = self.rotate_bytes is not None and f.size() >= self.rotate_bytes
        too_old = self.rotate_s is not None and time.monotonic() - f.opened >= self.rotate_s
        if too_big or too_old:
            self._closed_bytes += f.size()
            f.close(self._end_record())
            self._file = None
            self._part += 1
            self._file = self._open()

    def _end_record(self) -> dict[str, str]:
        return {"end": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "messages": str(self.messages)}

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval_s / 2):
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and put it on the disk (what makes a killed recording readable)."""
        with self._lock:
            if self._file is None:
                return
            try:
                self._file.flush()
            except OSError as exc:
                self._fail(exc)
                return
            now = time.monotonic()
            self._last_flush = now
            self._recent.append((now, self.messages))

    def health(self) -> RecordingHealth:
        with self._lock:
            now = time.monotonic()
            size = self._closed_bytes + (self._file.size() if self._file is not None else 0)
            rate = 0.0
            if len(self._recent) >= 2 and self._recent[-1][0] > self._recent[0][0]:
                (t0, n0), (t1, n1) = self._recent[0], self._recent[-1]
                rate = (n1 - n0) / (t1 - t0)
            return RecordingHealth(self.paths[-1], size, self.messages, rate, now - self._last_flush, self.error,
                                   self.lost)

    def close(self) -> None:
        """Finish the file; never raises and never hangs on a failed disk (the error stays in ``error``)."""
        self._stop.set()
        self._flusher.join(timeout=2)
        with self._lock:
            if self._file is not None:
                try:
                    self._file.close(self._end_record())
                except OSError as exc:
                    self._fail(exc)
                self._file = None

    def __enter__(self) -> MissionRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
