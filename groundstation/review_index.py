"""What review keeps of a mission to show it at any time within a second or so, in bounded memory.

:class:`PayloadStore`
    The telemetry payloads, in the order they were read, in zstd blocks of about
    :data:`BLOCK_BYTES` in an unnamed temporary file (gone when closed, or when the process ends):
    an hour of scans is about 1 GB of CDR, too much to hold. In memory stay 12 bytes of index per
    message and the :data:`CACHED_BLOCKS` blocks read last (what a seek or play reads again).
    Disk: about the mission files' size (zstd level 1), in the temporary directory.

:class:`MapSnapshots`
    The map as it stood at times through the mission, taken once while the mission is indexed at
    load. Each is a zstd-compressed pickle of the :class:`~groundstation.mapping.mission_map.MissionMap`
    without the parts that only grow, which are kept once and shared: the gamma readings (a
    restored layer is refilled in bulk from one copy of them all), the drawing track (list slices),
    the description and the estimator. A snapshot of a 100k-voxel map is about 0.3 MB. They are
    taken every ``interval_s`` of mission time; when together they pass ``budget_bytes``, every
    other one is dropped and the interval doubles. So their memory stays under the budget, and a
    seek restores the latest snapshot at or before its target and feeds at most one interval of
    messages after it (a bigger map means fewer snapshots, and slower seeks, not more memory).
"""

from __future__ import annotations

import io
import os
import pickle
import tempfile
import threading
from array import array
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import zstandard

from groundstation.mapping.gamma import GammaArrays, GammaLayer
from groundstation.mapping.mission_map import GammaTrack, MissionMap
from robot_agent.description import RobotDescription

BLOCK_BYTES = 1 << 20  # payload per compressed block: a few seconds of telemetry
CACHED_BLOCKS = 8  # a seek reads a few blocks (5 s of full-rate telemetry is about 1.3 MB)
SNAPSHOT_S = 5.0  # mission seconds between map snapshots (a seek feeds at most this much after one)
SNAPSHOT_BUDGET_BYTES = 256 << 20
GAMMA_PULL_EVERY = 1000  # readings copied out of the layer being built at least this often (< its capacity)


class PayloadStore:
    """Payloads by number (the order of :meth:`append`), compressed in a temporary file."""

    def __init__(self, block_bytes: int = BLOCK_BYTES, cached_blocks: int = CACHED_BLOCKS) -> None:
        self.block_bytes = int(block_bytes)
        self.cached_blocks = max(1, int(cached_blocks))
        self._file = tempfile.TemporaryFile(prefix="mirrax-review-")  # noqa: SIM115 - open until close()
        self._compress = zstandard.ZstdCompressor(level=1)  # fast: load time matters more than disk
        self._decompress = zstandard.ZstdDecompressor()
        self._open: list[bytes] = []  # the block being filled
        self._open_bytes = 0
        self._block = array("i")  # per payload: its block, its offset in it, its length
        self._offset = array("i")
        self._length = array("i")
        self._blocks: list[tuple[int, int]] = []  # (file offset, compressed length)
        self._written = 0
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._lock = threading.Lock()
        self.raw_bytes = 0

    def __len__(self) -> int:
        return len(self._length)

    @property
    def stored_bytes(self) -> int:
        return self._written

    def append(self, data: bytes) -> int:
        n = len(self._length)
        self._block.append(len(self._blocks))
        self._offset.append(self._open_bytes)
        self._length.append(len(data))
        self._open.append(data)
        self._open_bytes += len(data)
        self.raw_bytes += len(data)
        if self._open_bytes >= self.block_bytes:
            self._close_block()
        return n

    def _close_block(self) -> None:
        if not self._open:
            return
        packed = self._compress.compress(b"".join(self._open))
        self._file.write(packed)
        self._blocks.append((self._written, len(packed)))
        self._written += len(packed)
        self._open, self._open_bytes = [], 0

    def finish(self) -> None:
        """The last block out; call before :meth:`get`."""
        self._close_block()
        self._file.flush()

    def get(self, n: int) -> bytes:
        b, start, length = self._block[n], self._offset[n], self._length[n]
        with self._lock:
            block = self._cache.get(b)
            if block is None:
                offset, size = self._blocks[b]
                block = self._decompress.decompress(os.pread(self._file.fileno(), size, offset))
                self._cache[b] = block
                if len(self._cache) > self.cached_blocks:
                    self._cache.popitem(last=False)
            else:
                self._cache.move_to_end(b)
        return block[start:start + length]

    def close(self) -> None:
        self._cache.clear()
        self._file.close()


class BulkGammaLayer(GammaLayer):
    """A GammaLayer filled in one go with what the first ``n`` readings leave in it: a restored
    snapshot's (20,000 appends take 0.3-1 s; a seek has under 2)."""

    @classmethod
    def after(cls, capacity: int, readings: GammaArrays, n: int) -> BulkGammaLayer:
        layer = cls(capacity)
        first = max(0, n - capacity)
        slot = np.arange(first, n) % capacity  # reading j sits in slot j % capacity, as append puts it
        layer._stamps[slot] = readings.stamps[first:n]
        layer._counts[slot] = readings.counts[first:n]
        layer._live[slot] = readings.live_time_s[first:n]
        layer._interval[slot] = readings.interval_s[first:n]
        layer._pos[slot] = readings.positions[first:n]
        layer._bore[slot] = readings.boresights[first:n]
        layer._next = n
        layer.version = n
        return layer


def _no_readings() -> GammaArrays:
    return GammaArrays(np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0),
                       np.zeros((0, 3)), np.zeros((0, 3)))


@dataclass(frozen=True, slots=True)
class MapSnapshot:
    stamp: float  # the stamp of the last message fed
    cursor: int  # the next message to feed
    replay_state: Any  # the replay's own small state at that point (pose, joints, trail length...)
    blob: bytes  # zstd(pickle(map)), the shared parts by reference


class _SharedPartsPickler(pickle.Pickler):
    def __init__(self, file: io.BytesIO, mission_map: MissionMap) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.map = mission_map

    def persistent_id(self, obj: Any) -> Any:
        mm = self.map
        if obj is mm.gamma:
            return ("gamma", mm.gamma.total)
        if obj is mm.track:
            return ("track", len(mm.track.rates))
        if obj is mm.desc:
            return ("desc",)
        if obj is mm.estimator:
            return ("estimator",)
        return None


class _SharedPartsUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BytesIO, snapshots: MapSnapshots) -> None:
        super().__init__(file)
        self.snapshots = snapshots

    def persistent_load(self, pid: Any) -> Any:
        s = self.snapshots
        what = pid[0]
        if what == "gamma":
            return BulkGammaLayer.after(s.gamma_capacity, s.gamma_readings, pid[1])
        if what == "track":
            t, n = s.track, pid[1]
            return GammaTrack(t.positions[:n], t.boresights[:n], t.rates[:n])
        if what == "desc":
            return s.desc
        if what == "estimator":
            return s.estimator
        raise pickle.UnpicklingError(f"unknown shared part {what!r}")


class MapSnapshots:
    """Snapshots of ``building`` (the map the load-time index feeds) as it goes; see the module doc."""

    def __init__(self, building: MissionMap, *, interval_s: float = SNAPSHOT_S,
                 budget_bytes: int = SNAPSHOT_BUDGET_BYTES) -> None:
        if not interval_s > 0:
            raise ValueError(f"snapshot interval must be positive, got {interval_s}")
        self.building: MissionMap | None = building  # until finish(); then only its shared parts are kept
        self.desc: RobotDescription = building.desc
        self.estimator = building.estimator
        self.track = building.track
        self.gamma_capacity = building.gamma.capacity
        self.interval_s = float(interval_s)
        self.budget_bytes = int(budget_bytes)
        self.snapshots: list[MapSnapshot] = []
        self.nbytes = 0
        self.thinned = 0  # times every other snapshot was dropped for the budget
        self._compress = zstandard.ZstdCompressor(level=3)
        self._decompress = zstandard.ZstdDecompressor()
        self._gamma_pieces: list[GammaArrays] = []
        self._gamma_pulled = 0
        self.gamma_readings = _no_readings()  # every reading fed, in order (after finish)

    def due(self, stamp: float, start: float) -> bool:
        last = self.snapshots[-1].stamp if self.snapshots else start
        return stamp - last >= self.interval_s

    def take(self, stamp: float, cursor: int, replay_state: Any) -> None:
        mm = self._building()
        mm.take_dirty()  # nobody draws the map being built: its changed-chunk set need not be kept
        buf = io.BytesIO()
        _SharedPartsPickler(buf, mm).dump(mm)
        # A copy of the exact size: zstandard's compress() result keeps an allocation of its input's size.
        blob = memoryview(self._compress.compress(buf.getbuffer())).tobytes()
        snap = MapSnapshot(stamp, cursor, replay_state, blob)
        self.snapshots.append(snap)
        self.nbytes += len(snap.blob)
        while self.nbytes > self.budget_bytes and len(self.snapshots) > 1:
            self.snapshots = self.snapshots[1::2]
            self.nbytes = sum(len(s.blob) for s in self.snapshots)
            self.interval_s *= 2
            self.thinned += 1

    def _building(self) -> MissionMap:
        if self.building is None:
            raise RuntimeError("the snapshots are finished: nothing is being built")
        return self.building

    def gamma_added(self) -> None:
        """After each reading fed to ``building``: its readings are copied out before the layer wraps."""
        layer = self._building().gamma
        if layer.total - self._gamma_pulled >= min(GAMMA_PULL_EVERY, layer.capacity):
            self._pull_gamma()

    def _pull_gamma(self) -> None:
        layer = self._building().gamma
        new = layer.total - self._gamma_pulled
        if new > 0:
            held = layer.arrays()
            self._gamma_pieces.append(held.select(slice(len(held) - new, None)))
            self._gamma_pulled = layer.total

    def finish(self) -> None:
        """The index is built: the readings into one copy (what restored layers are filled from)."""
        self._pull_gamma()
        pieces = self._gamma_pieces
        if pieces:
            self.gamma_readings = GammaArrays(*(np.concatenate([getattr(p, f) for p in pieces]) for f in (
                "stamps", "counts", "live_time_s", "interval_s", "positions", "boresights")))
        self._gamma_pieces = []
        self.building = None  # the map at the end of the mission: not kept

    def at_or_before(self, stamp: float) -> MapSnapshot | None:
        """The latest snapshot whose state is of ``stamp`` or earlier."""
        snaps = self.snapshots
        lo, hi = 0, len(snaps)
        while lo < hi:
            mid = (lo + hi) // 2
            if snaps[mid].stamp <= stamp:
                lo = mid + 1
            else:
                hi = mid
        return snaps[lo - 1] if lo else None

    def restore(self, snap: MapSnapshot) -> MissionMap:
        """A new map, as ``building`` was when ``snap`` was taken."""
        raw = self._decompress.decompress(snap.blob)
        return _SharedPartsUnpickler(io.BytesIO(raw), self).load()


__all__ = ["BulkGammaLayer", "MapSnapshot", "MapSnapshots", "PayloadStore", "SNAPSHOT_BUDGET_BYTES", "SNAPSHOT_S"]
