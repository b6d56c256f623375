"""The mission map between threads: one writer, the render thread reading.

:class:`SharedMap` holds a :class:`~groundstation.mapping.mission_map.MissionMap` behind one lock:
its one writer (the live worker, or the review's timeline thread) changes ``map`` holding
``lock``, a scan or a message at a time, and the render thread reads through the methods here
(``chunk`` takes the lock only with a timeout, so the 3D view never waits on the map). The source
estimate (about 1 s for 2000 readings: several sources, attenuated) runs outside the lock on a
copy of its inputs.

:class:`MapWorker` is the live station's: Zenoh's callbacks (through the link's telemetry
listeners) append to a bounded inbox and return; the worker thread moves the inbox into the map,
places the scans whose pose has come (a scan newer than the last odom waits up to POSE_WAIT_S),
and now and then re-runs the source estimate. Frames and units: the mission map's.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from groundstation.mapping.gamma_sources import SourcesEstimate
from groundstation.mapping.mission_map import LiveScan, MapConfig, MapStats, MissionMap
from groundstation.mapping.voxels import ChunkKey
from robot_agent.description import RobotDescription

log = logging.getLogger("mirrax.station.map")

INBOX_MESSAGES = 20_000  # about a minute of telemetry: only a stuck worker fills it
IDLE_WAKE_S = 0.1  # the worker looks again this often with no message (a scan's pose wait runs out)


class SharedMap:
    """A MissionMap that one thread writes (holding ``lock``) and the render thread reads."""

    def __init__(self, mission_map: MissionMap) -> None:
        self.map = mission_map
        self.lock = threading.Lock()
        self.config: MapConfig = mission_map.config
        self.chunk_size = mission_map.chunk_size

    # -- for the writer -------------------------------------------------------------------------

    def update_estimate(self, now: float) -> bool:
        """The estimate step, if due, with the map locked only to copy its inputs and take the result."""
        with self.lock:
            job = self.map.begin_estimate(now)
        if job is None:
            return False
        job.run()
        with self.lock:
            return self.map.finish_estimate(job)

    def snapshot(self) -> MissionMap:
        """A deep copy of the map, independent of it."""
        with self.lock:
            return copy.deepcopy(self.map)

    # -- for the render thread ------------------------------------------------------------------

    def chunk(self, key: ChunkKey, timeout: float = 0.05) -> tuple[np.ndarray, np.ndarray | None] | None:
        """(points float32, values or None) of one chunk; None if the map is busy (try later)."""
        if not self.lock.acquire(timeout=timeout):
            return None
        try:
            return self.map.chunk(key)
        finally:
            self.lock.release()

    def take_dirty(self) -> set[ChunkKey]:
        with self.lock:
            return self.map.take_dirty()

    def all_chunks(self) -> set[ChunkKey]:
        with self.lock:
            return self.map.all_chunks()

    def live_scan(self, topic: str) -> LiveScan | None:
        with self.lock:
            return self.map.live_scan(topic)

    def gamma_since(self, start: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self.lock:
            return self.map.gamma_since(start)

    @property
    def stats(self) -> MapStats:
        """A copy of the map's counters."""
        with self.lock:
            return replace(self.map.stats)

    @property
    def estimate(self) -> SourcesEstimate | None:
        return self.map.estimate  # replaced whole, never changed in place

    @property
    def estimate_seq(self) -> int:
        return self.map.estimate_seq


class MapWorker(SharedMap):
    """The live map: telemetry in from any thread (:meth:`add_message`), built in its own thread."""

    def __init__(self, desc: RobotDescription, config: MapConfig | None = None, site: Any | None = None) -> None:
        super().__init__(MissionMap(desc, config, site))  # site: the gamma estimate's site model
        self._inbox: deque[tuple[str, Any, float]] = deque(maxlen=INBOX_MESSAGES)
        self.messages_dropped = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def add_message(self, topic: str, msg: Any, arrived: float | None = None) -> None:
        """Queue one decoded telemetry message (any thread; returns at once). ``arrived``: the
        station's monotonic time of arrival, now if None."""
        if len(self._inbox) == INBOX_MESSAGES:
            self.messages_dropped += 1  # the append drops the oldest
        self._inbox.append((topic, msg, time.monotonic() if arrived is None else arrived))
        self._wake.set()

    @property
    def stats(self) -> MapStats:
        return replace(super().stats, messages_dropped=self.messages_dropped)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="station-mapper", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(IDLE_WAKE_S)
            self._wake.clear()
            try:
                self._step()
            except Exception:  # noqa: BLE001 - keep mapping whatever one step did
                log.exception("map worker: a step failed")

    def _step(self) -> None:
        """Each scan whose pose has come, one lock hold each, then the estimate if due. Before each
        scan, what has arrived goes into the map: a scan waits for its pose to arrive, not for this
        thread to catch up."""
        while not self._stop.is_set():
            with self.lock:
                self._take_inbox()
                try:
                    if not self.map.insert_next_scan(time.monotonic()):
                        break
                except Exception:  # noqa: BLE001 - the scan is dropped; the next may be fine
                    log.exception("map worker: a scan could not be placed")
        self.update_estimate(time.monotonic())

    def _take_inbox(self) -> None:
        while self._inbox:
            topic, msg, arrived = self._inbox.popleft()
            try:
                self.map.add_message(topic, msg, arrived)
            except Exception:  # noqa: BLE001 - one bad message must not stop the map
                log.exception("map worker: a %s message could not be used", topic)
