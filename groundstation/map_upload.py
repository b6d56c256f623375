"""One browser's copy of the map: which voxels it holds, and the small deltas that bring it up to date.

Each browser (viser client) has its own :class:`MapUploader` drawing into its own scene
(``client.scene``), so its colouring and point size are its own and a slow browser delays only
itself. The map is the shared :class:`~groundstation.map_worker.SharedMap`; the uploader only reads it.

What the browser is sent: per map chunk a frame ``/map/chunk_<i>_<j>_<k>`` at the chunk's corner
and, under it, the chunk's voxels as at most MAX_PIECES point clouds ``p<n>``: positions float16
relative to the corner (within 0.25 mm in a 1 m chunk: a voxel centre is (v + 0.5) * voxel_size),
colours uint8, 9 bytes a voxel. The station never sends a voxel it has sent unless the chunk is
re-sent whole.

Why deltas: while the LiDAR sweeps, a chunk of a few thousand voxels gains a few tens a round.
Re-sending every changed chunk whole cost 1.7x the LiDAR points' own bytes (issue 11); sending
only what the browser lacks costs the new voxels once, plus the occasional whole chunk:

- A chunk's new voxels go out as a new piece once there are MIN_DELTA_VOXELS of them, or
  DELTA_GROWTH of what the browser holds of that chunk, or the oldest has waited MAX_DELAY_S
  (the live scans show what the LiDAR sees now; the map may follow a few seconds later).
- A chunk is re-sent whole as one piece ("rebased") when it would need more than MAX_PIECES
  pieces (each is a scene node and a draw call in the browser), when a voxel the browser holds
  changed colour (gamma colouring: its value rose; at most every MAX_DELAY_S), when a voxel it
  holds left the map (a review seek back in time), and for every chunk when the colouring changes.
- An empty chunk (evicted or cleared) is removed.

In steady scanning that is 0.25-0.35x the LiDAR points' own bytes, where whole chunks cost 1.4x
and more as the chunks fill (3.5x after a minute): ``bench/bench_station_bytes.py``.

The uploader keeps, per chunk, the sorted local ids of the voxels the browser holds, and their
colours when those can change (gamma colouring): 4 to 7 bytes a voxel. That record is what a
delta is computed against. Threads: :meth:`run` in the render thread, the setters from viser's
GUI callbacks; one lock.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.map_worker import SharedMap
from groundstation.mapping.colour import GAMMA_SCALE_CPS, height_colours, log_colours
from groundstation.mapping.voxels import ChunkKey

NO_VALUE_RGB = (110, 110, 118)  # map voxels that no gamma reading looked at
MIN_DELTA_VOXELS = 128  # a new piece is worth a scene node from this many new voxels ...
DELTA_GROWTH = 0.2  # ... or from this fraction of what the browser holds of the chunk ...
MAX_DELAY_S = 3.0  # ... or once the oldest change has waited this long
MAX_PIECES = 8  # point clouds a chunk may be drawn as before it is re-sent whole
MAP_ROOT = "/map"


def chunk_node_name(key: ChunkKey) -> str:
    return f"{MAP_ROOT}/chunk_" + "_".join(f"m{-int(v)}" if int(v) < 0 else str(int(v)) for v in key)


@dataclass
class MapStyle:
    """How one browser colours and sizes the map."""

    colour_by: str = "height"  # or "gamma"
    z_min: float = 0.0
    z_max: float = 2.5
    point_size: float = 0.02


def map_colours(points: np.ndarray, values: np.ndarray | None, style: MapStyle) -> np.ndarray:
    """(N, 3) uint8 colours of voxel centres: by height, or by gamma value (grey where none)."""
    if style.colour_by == "gamma":
        cols = np.empty((len(points), 3), dtype=np.uint8)
        cols[:] = NO_VALUE_RGB
        if values is not None:
            ok = np.isfinite(values)
            if ok.any():
                cols[ok] = log_colours(values[ok], *GAMMA_SCALE_CPS)
        return cols
    return height_colours(points[:, 2], style.z_min, style.z_max)


@dataclass(frozen=True)
class UploadProgress:
    """One browser's map chunks, for the status text."""

    nodes: frozenset[ChunkKey] = frozenset()  # the chunks drawn in it
    pending: frozenset[ChunkKey] = frozenset()  # the chunks it is behind on


@dataclass
class HeldChunk:
    """What one browser holds of one chunk."""

    frame: Any  # the chunk's frame node, at its corner
    ids: np.ndarray  # sorted int32 local voxel ids (x-major inside the chunk, as the map's)
    rgb: np.ndarray | None  # (len(ids), 3) uint8 colours, kept only when they can change (gamma colouring)
    pieces: list[Any] = field(default_factory=list)  # point cloud nodes under the frame, oldest first
    next_piece: int = 0


@dataclass
class PendingChunk:
    since: float  # when the browser's copy of the chunk first fell behind (monotonic s)
    changed: bool = True  # marked dirty since it was last looked at
    rebase: bool = False  # re-send it whole at once (the colouring changed)


class MapUploader:
    """Keeps one browser's copy of the map up to date within a byte budget per round."""

    def __init__(self, scene: Any, map_view: SharedMap, style: MapStyle) -> None:
        self.scene = scene  # a viser SceneApi (client.scene) or anything with add_frame / add_point_cloud
        self.map = map_view
        self.style = style
        self.pending: OrderedDict[ChunkKey, PendingChunk] = OrderedDict()
        self.held: dict[ChunkKey, HeldChunk] = {}
        self.voxels_held = 0
        self.bytes_sent = 0
        self.pieces_sent = 0
        self.rebases = 0
        self._lock = threading.RLock()
        self._closed = False

    def progress(self) -> UploadProgress:
        with self._lock:
            return UploadProgress(frozenset(self.held), frozenset(self.pending))

    # -- what to look at -------------------------------------------------------------------------

    def mark(self, keys: Iterable[ChunkKey], now: float) -> None:
        """These chunks changed in the map."""
        with self._lock:
            for key in keys:
                p = self.pending.get(key)
                if p is None:
                    self.pending[key] = PendingChunk(now)
                else:
                    p.changed = True

    def show_map(self, map_view: SharedMap, now: float) -> None:
        """Draw ``map_view`` from now on (a new browser, or a review seek): each of its chunks is
        brought up to date at once, chunks it lacks are removed."""
        with self._lock:
            self.map = map_view
            keep = map_view.all_chunks()
            for key in [k for k in self.held if k not in keep]:
                self._drop(key)
            self.pending.clear()
            for key in sorted(keep):
                self.pending[key] = PendingChunk(now - MAX_DELAY_S)

    def redraw_all(self, now: float) -> None:
        """Re-send every chunk whole (the colouring changed)."""
        with self._lock:
            for key in set(self.held) | self.map.all_chunks():
                p = self.pending.setdefault(key, PendingChunk(now))
                p.changed = p.rebase = True

    # -- style --------------------------------------------------------------------------------

    def set_colour_by(self, mode: str, now: float) -> None:
        with self._lock:
            if mode != self.style.colour_by:
                self.style.colour_by = mode
                self.redraw_all(now)

    def set_point_size(self, size: float) -> None:
        with self._lock:
            self.style.point_size = size
            for held in self.held.values():
                for piece in held.pieces:
                    piece.point_size = size

    # -- sending ------------------------------------------------------------------------------

    def run(self, budget_bytes: int, now: float, *, flush: bool = False) -> int:
        """Bring chunks up to date, oldest first, until ``budget_bytes`` are sent; ``flush``:
        send every change now, whatever its size and age. Returns the bytes sent."""
        sent = 0
        with self._lock:
            if self._closed:
                return 0
            for key in list(self.pending):
                if sent >= budget_bytes:
                    break
                p = self.pending[key]
                due = flush or p.rebase or now - p.since >= MAX_DELAY_S
                if not (p.changed or due):
                    continue  # looked at since its last change, and not due yet
                got = self.map.chunk(key)
                if got is None:
                    break  # the map is busy: next round
                p.changed = False
                done, nbytes = self._update_chunk(key, got[0], got[1], due=due, rebase=p.rebase)
                sent += nbytes
                if done:
                    del self.pending[key]
            self.bytes_sent += sent
        return sent

    def close(self) -> None:
        """Remove every map node from the browser and send nothing more."""
        with self._lock:
            for key in list(self.held):
                self._drop(key)
            self.pending.clear()
            self._closed = True

    def _local_ids(self, key: ChunkKey, points: np.ndarray) -> np.ndarray:
        vs = self.map.config.voxel_size
        k = int(round(self.map.chunk_size / vs))
        loc = np.floor(points.astype(np.float64) / vs).astype(np.int64) - np.asarray(key, dtype=np.int64) * k
        return ((loc[:, 0] * k + loc[:, 1]) * k + loc[:, 2]).astype(np.int32)  # below k^3: 125,000 at 2 cm

    def _update_chunk(self, key: ChunkKey, points: np.ndarray, values: np.ndarray | None, *, due: bool,
                      rebase: bool) -> tuple[bool, int]:
        """Send what the browser lacks of one chunk, if it is time. Returns (up to date, bytes sent)."""
        held = self.held.get(key)
        if len(points) == 0:
            if held is not None:
                self._drop(key)
            return True, 0
        ids = self._local_ids(key, points)
        if ids.size > 1 and not bool(np.all(ids[1:] > ids[:-1])):
            order = np.argsort(ids, kind="stable")  # the map gives them sorted; do not depend on it
            ids, points = ids[order], points[order]
            values = None if values is None else values[order]
        colours = map_colours(points, values, self.style)
        if held is None:
            if due or ids.size >= MIN_DELTA_VOXELS:
                return True, self._send_whole(key, ids, points, colours)
            return False, 0
        pos = np.minimum(np.searchsorted(held.ids, ids), held.ids.size - 1)
        is_held = held.ids[pos] == ids
        kept = int(np.count_nonzero(is_held))
        if rebase or kept < held.ids.size:
            return True, self._send_whole(key, ids, points, colours)  # re-coloured at once, or voxels gone
        if held.rgb is not None and bool(np.any(colours[is_held] != held.rgb[pos[is_held]])):
            if not due:
                return False, 0
            return True, self._send_whole(key, ids, points, colours)
        new = ~is_held
        n_new = ids.size - kept
        if n_new == 0:
            return True, 0
        if not (due or n_new >= max(MIN_DELTA_VOXELS, DELTA_GROWTH * held.ids.size)):
            return False, 0
        if len(held.pieces) >= MAX_PIECES:
            return True, self._send_whole(key, ids, points, colours)
        nbytes = self._add_piece(key, held, points[new], colours[new])
        held.ids = ids  # held was a subset of ids (kept == held.ids.size): now it is all of them
        if held.rgb is not None:
            held.rgb = colours
        self.voxels_held += n_new
        return True, nbytes

    def _corner(self, key: ChunkKey) -> np.ndarray:
        return np.asarray(key, dtype=np.float64) * self.map.chunk_size

    def _add_piece(self, key: ChunkKey, held: HeldChunk, points: np.ndarray, colours: np.ndarray) -> int:
        local = (points.astype(np.float64) - self._corner(key)).astype(np.float16)
        held.pieces.append(self.scene.add_point_cloud(
            f"{chunk_node_name(key)}/p{held.next_piece}", local, colours, point_size=self.style.point_size,
            point_shape="square", precision="float16", point_shading="flat"))
        held.next_piece += 1
        self.pieces_sent += 1
        return local.nbytes + colours.nbytes

    def _send_whole(self, key: ChunkKey, ids: np.ndarray, points: np.ndarray, colours: np.ndarray) -> int:
        """Send the chunk as one piece; the pieces it replaces go after it (no gap in the drawing)."""
        rgb = colours.copy() if self.style.colour_by == "gamma" else None
        held = self.held.get(key)
        if held is None:
            frame = self.scene.add_frame(chunk_node_name(key), show_axes=False, position=tuple(self._corner(key)))
            held = self.held[key] = HeldChunk(frame, ids, rgb)
            old_pieces, old_size = [], 0
        else:
            old_pieces, old_size = held.pieces, held.ids.size
            held.pieces = []
            self.rebases += 1
        nbytes = self._add_piece(key, held, points, colours)
        for piece in old_pieces:
            piece.remove()
        held.ids, held.rgb = ids, rgb
        self.voxels_held += ids.size - old_size
        return nbytes

    def _drop(self, key: ChunkKey) -> None:
        held = self.held.pop(key)
        held.frame.remove()  # and the pieces under it
        self.voxels_held -= held.ids.size
