"""A sparse voxel map in chunks, so that the app re-sends only the chunks that changed.

Voxels
    A point p falls in the voxel of integer index v = floor(p / voxel_size) (per axis, in odom),
    exactly as ``np.floor(p / voxel_size)`` computes it. Each occupied voxel keeps a hit count
    (points that fell in it, uint32) and, once any point with a value fell in it, an optional
    float32 value kept as the maximum (NaN: no value yet). A voxel is drawn at its *centre*
    (v + 0.5) * voxel_size, not at the centroid of its points: a centre needs no per-voxel sums
    (8 bytes a voxel instead of 32), never moves once placed (so a re-sent chunk only changes
    where something changed), and at 2 cm is finer than the top LiDAR's +-30 mm noise anyway.
    The set of occupied voxels is the set np.unique(floor(p / voxel_size)) of all points ever
    inserted (less evictions); open3d's voxel_down_sample covers the same kind of grid but
    anchored at the cloud's min bound - voxel_size / 2, so its count differs only by alignment.

Chunks
    Cubes of k voxels a side, k = round(chunk_size / voxel_size) (the effective chunk size is
    k * voxel_size: ``chunk_size`` property). Chunk key c = floor(v / k), a tuple of three ints;
    a chunk spans [c * k * voxel_size, (c + 1) * k * voxel_size) per axis. Each chunk holds its
    voxels as a sorted int32 array of local ids (x-major inside the chunk) with parallel count and
    value arrays: a lookup is np.searchsorted, new voxels are merged in with one copy of the chunk.

Insert
    One np.unique (or lexsort with values) over the packed 64-bit (chunk, local) keys of the batch,
    then per touched chunk a searchsorted and, for new voxels, a merge. A chunk *changed* when a
    new voxel appeared in it or a voxel's value rose; a hit count going up alone is not a change
    (re-inserting the same points changes nothing). Non-finite points, and points beyond the key
    range (+-2^(b-1) chunks, b = (63 - bits of k^3) // 3: +-16384 chunks of 1 m by default), are
    dropped and counted in ``rejected_points``.

Memory and eviction
    When an insert leaves more than ``max_voxels`` voxels, whole chunks are evicted, the least
    recently updated first, until at most max_voxels remain. "Updated" means any insert landed
    points in the chunk, changed or not: the chunk the LiDAR is looking at now is the one to keep.
    An evicted chunk is reported as changed (returned and dirty) and ``chunk_points`` of it is
    empty: that is how the app learns to remove it. ``evicted_voxels`` counts what was dropped.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

ChunkKey = tuple[int, int, int]

_SLAB = 1 << 16  # points per pass of a big insert
_CHUNK_OVERHEAD_BYTES = 600  # the chunk object, its dict entry and three numpy array headers
_EMPTY_POINTS = np.zeros((0, 3), dtype=np.float32)
_EMPTY_POINTS.setflags(write=False)


class _Chunk:
    __slots__ = ("bounds", "counts", "keys", "values")

    def __init__(self, keys: np.ndarray, counts: np.ndarray, values: np.ndarray | None) -> None:
        self.keys = keys  # int32, sorted, unique local ids
        self.counts = counts  # uint32
        self.values = values  # float32 (NaN: none) or None when no value ever landed here
        self.bounds: tuple[np.ndarray, np.ndarray] = (np.zeros(3, np.int64), np.zeros(3, np.int64))  # local min / max

    def nbytes(self) -> int:
        v = 0 if self.values is None else self.values.nbytes
        return self.keys.nbytes + self.counts.nbytes + v + _CHUNK_OVERHEAD_BYTES


def _merge(old: np.ndarray, keep: np.ndarray, dest_new: np.ndarray, new: np.ndarray) -> np.ndarray:
    out = np.empty(keep.size, dtype=old.dtype)
    out[keep] = old
    out[dest_new] = new
    return out


class VoxelMap:
    """Sparse occupancy at ``voxel_size`` in chunks of ``chunk_size``, at most ``max_voxels``."""

    def __init__(self, voxel_size: float = 0.02, chunk_size: float = 1.0, max_voxels: int = 5_000_000) -> None:
        if not voxel_size > 0:
            raise ValueError(f"voxel size must be positive, got {voxel_size}")
        if not chunk_size >= voxel_size:
            raise ValueError(f"chunk size {chunk_size} must be at least the voxel size {voxel_size}")
        if max_voxels < 1:
            raise ValueError(f"max_voxels must be at least 1, got {max_voxels}")
        self.voxel_size = float(voxel_size)
        self.k = max(1, int(round(chunk_size / voxel_size)))
        self.max_voxels = int(max_voxels)
        self._bits_local = max(1, (self.k**3 - 1).bit_length())
        self._bits_chunk = (63 - self._bits_local) // 3
        if self._bits_chunk < 8:
            raise ValueError(f"chunk of {self.k} voxels a side is too large for 64-bit keys")
        self._off = 1 << (self._bits_chunk - 1)
        self._cmask = (1 << self._bits_chunk) - 1
        self._lmask = (1 << self._bits_local) - 1
        self._chunks: OrderedDict[int, _Chunk] = OrderedDict()  # least recently updated first
        self._dirty: set[int] = set()
        self._n = 0
        self._bytes = 0
        self.evicted_voxels = 0
        self.evicted_chunks = 0
        self.rejected_points = 0
        self.inserted_points = 0
        self.version = 0  # bumped on every change (new voxel, value rise, eviction, clear)

    # -- keys ---------------------------------------------------------------------------------

    @property
    def chunk_size(self) -> float:
        """Effective chunk edge (m): k voxels."""
        return self.k * self.voxel_size

    def _pack_chunk(self, key: ChunkKey) -> int:
        o, b = self._off, self._bits_chunk
        cx, cy, cz = (int(v) + o for v in key)
        return (cx << (2 * b)) | (cy << b) | cz

    def _unpack_chunk(self, pid: int) -> ChunkKey:
        o, b, m = self._off, self._bits_chunk, self._cmask
        return ((pid >> (2 * b)) - o, ((pid >> b) & m) - o, (pid & m) - o)

    def _keys(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Packed (chunk << bits_local | local) int64 keys of the valid points, and the validity
        mask (None when every point is valid)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        q = np.floor(p / self.voxel_size)
        lim = float(self._off * self.k)
        ok = None
        if not np.abs(q).max(initial=0.0) < lim:  # NaN, inf or out of key range somewhere
            ok = np.all((q >= -lim) & (q < lim), axis=1)
            q = q[ok]
        # In float64 (exact: integers far below 2^53), which numpy does faster than int64 //.
        k = float(self.k)
        c = np.floor(q / k)
        loc = q - c * k
        ci = (c + self._off).astype(np.int64)
        b = self._bits_chunk
        pid = (ci[:, 0] << (2 * b)) | (ci[:, 1] << b) | ci[:, 2]
        lid = ((loc[:, 0] * k + loc[:, 1]) * k + loc[:, 2]).astype(np.int64)
        return (pid << self._bits_local) | lid, ok

    def chunk_of(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) int64 chunk keys of points (no validity check)."""
        v = np.floor(np.asarray(points, dtype=np.float64).reshape(-1, 3) / self.voxel_size).astype(np.int64)
        return v // self.k

    # -- insert -------------------------------------------------------------------------------

    def insert(self, points: np.ndarray, values: np.ndarray | None = None) -> set[ChunkKey]:
        """Add points (N, 3) in odom, with optional values (N,) kept per voxel as the max.

        Returns the keys of the chunks that changed (a new voxel, a value that rose, or evicted)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        vals = None
        if values is not None:
            vals = np.asarray(values, dtype=np.float64).reshape(-1)
            if vals.size != len(p):
                raise ValueError(f"{vals.size} values for {len(p)} points")
        if len(p) == 0:
            return set()
        if len(p) > _SLAB:  # big batches in slabs: bounded temporaries, and faster (cache)
            out: set[ChunkKey] = set()
            for i in range(0, len(p), _SLAB):
                out |= self.insert(p[i : i + _SLAB], None if vals is None else vals[i : i + _SLAB])
            return out
        key, ok = self._keys(p)
        self.rejected_points += int(len(p) - key.size)
        self.inserted_points += int(key.size)
        if key.size == 0:
            return set()
        if vals is None:
            ukey, cnt = np.unique(key, return_counts=True)
            vmax = None
        else:
            if ok is not None:
                vals = vals[ok]
            vals = np.where(np.isnan(vals), -np.inf, vals)
            order = np.lexsort((vals, key))  # by key, then value: the last of a run is its max
            ks = key[order]
            brk = np.flatnonzero(ks[1:] != ks[:-1])
            last = np.append(brk, ks.size - 1)
            ukey = ks[last]
            cnt = np.diff(np.concatenate(([-1], last)))
            vmax = vals[order][last].astype(np.float32)
            vmax[np.isneginf(vmax)] = np.nan
        cnt = cnt.astype(np.uint32)
        upid = ukey >> self._bits_local
        ulid = (ukey & self._lmask).astype(np.int32)
        edges = np.flatnonzero(upid[1:] != upid[:-1]) + 1
        starts = np.concatenate(([0], edges)).tolist()
        ends = np.concatenate((edges, [ukey.size])).tolist()
        pids = upid[starts].tolist()

        changed: set[int] = set()
        chunks = self._chunks
        for pid, a, b in zip(pids, starts, ends):
            loc = ulid[a:b]
            cn = cnt[a:b]
            vs = None if vmax is None else vmax[a:b]
            ch = chunks.get(pid)
            if ch is None:
                values_arr = None if vs is None else vs.copy()
                ch = _Chunk(loc.copy(), cn.copy(), values_arr)
                ch.bounds = self._local_bounds(loc)
                chunks[pid] = ch
                self._n += loc.size
                self._bytes += ch.nbytes()
                changed.add(pid)
                continue
            chunks.move_to_end(pid)
            if self._update_chunk(ch, loc, cn, vs):
                changed.add(pid)

        if self._n > self.max_voxels:
            changed |= self._evict()
        if changed:
            self._dirty |= changed
            self.version += 1
        return {self._unpack_chunk(pid) for pid in changed}

    def _update_chunk(self, ch: _Chunk, loc: np.ndarray, cn: np.ndarray, vs: np.ndarray | None) -> bool:
        ks = ch.keys
        m = ks.size
        pos = np.searchsorted(ks, loc)
        hit = ks[np.minimum(pos, m - 1)] == loc
        all_hit = bool(hit.all())
        ph = pos if all_hit else pos[hit]
        ch.counts[ph] += cn if all_hit else cn[hit]
        changed = False
        if vs is not None:
            if ch.values is None:
                ch.values = np.full(m, np.nan, dtype=np.float32)
                self._bytes += ch.values.nbytes
            vh = vs if all_hit else vs[hit]
            old = ch.values[ph]
            rise = vh > old
            rise |= np.isnan(old) & ~np.isnan(vh)
            if rise.any():
                ch.values[ph[rise]] = vh[rise]
                changed = True
        if all_hit:
            return changed
        new = ~hit
        dest = pos[new] + np.arange(int(new.sum()))
        keep = np.ones(m + dest.size, dtype=bool)
        keep[dest] = False
        before = ch.nbytes()
        ch.keys = _merge(ks, keep, dest, loc[new])
        ch.counts = _merge(ch.counts, keep, dest, cn[new])
        if ch.values is not None:
            nv = vs[new] if vs is not None else np.full(dest.size, np.nan, dtype=np.float32)
            ch.values = _merge(ch.values, keep, dest, nv)
        lo, hi = self._local_bounds(loc[new])
        ch.bounds = (np.minimum(ch.bounds[0], lo), np.maximum(ch.bounds[1], hi))
        self._n += dest.size
        self._bytes += ch.nbytes() - before
        return True

    def _evict(self) -> set[int]:
        gone: set[int] = set()
        while self._n > self.max_voxels and self._chunks:
            pid, ch = self._chunks.popitem(last=False)
            self._n -= ch.keys.size
            self._bytes -= ch.nbytes()
            self.evicted_voxels += ch.keys.size
            self.evicted_chunks += 1
            gone.add(pid)
        return gone

    def clear(self) -> None:
        """Remove every voxel; every chunk that held any becomes dirty (and empty)."""
        if self._chunks:
            self._dirty |= set(self._chunks)
            self.version += 1
        self._chunks.clear()
        self._n = 0
        self._bytes = 0

    # -- change tracking ----------------------------------------------------------------------

    def take_dirty(self) -> set[ChunkKey]:
        """Chunks changed since the last call (then forgotten). An empty chunk_points means removed."""
        d, self._dirty = self._dirty, set()
        return {self._unpack_chunk(pid) for pid in d}

    # -- queries ------------------------------------------------------------------------------

    def __len__(self) -> int:
        return self._n

    def __contains__(self, key: object) -> bool:
        return isinstance(key, tuple) and len(key) == 3 and self._pack_chunk(key) in self._chunks

    def chunk_keys(self) -> list[ChunkKey]:
        """Keys of the chunks held, least recently updated first."""
        return [self._unpack_chunk(pid) for pid in self._chunks]

    def _chunk(self, key: ChunkKey) -> _Chunk | None:
        return self._chunks.get(self._pack_chunk(key))

    def _local_index(self, keys: np.ndarray) -> np.ndarray:
        k = self.k
        lid = keys.astype(np.int64)
        return np.column_stack((lid // (k * k), (lid // k) % k, lid % k))

    def _local_bounds(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        li = self._local_index(keys)
        return li.min(axis=0), li.max(axis=0)

    def chunk_indices(self, key: ChunkKey) -> np.ndarray:
        """(M, 3) int64 voxel indices of the chunk (empty when it holds none)."""
        ch = self._chunk(key)
        if ch is None:
            return np.zeros((0, 3), dtype=np.int64)
        return self._local_index(ch.keys) + np.asarray(key, dtype=np.int64) * self.k

    def chunk_points(self, key: ChunkKey) -> np.ndarray:
        """(M, 3) float32 voxel centres of the chunk, in the order of chunk_values / chunk_counts."""
        ch = self._chunk(key)
        if ch is None:
            return _EMPTY_POINTS
        idx = self._local_index(ch.keys) + np.asarray(key, dtype=np.int64) * self.k
        return ((idx + 0.5) * self.voxel_size).astype(np.float32)

    def chunk_values(self, key: ChunkKey) -> np.ndarray | None:
        """(M,) float32 max values of the chunk's voxels (NaN where none), or None if it has none."""
        ch = self._chunk(key)
        return None if ch is None or ch.values is None else ch.values.copy()

    def chunk_counts(self, key: ChunkKey) -> np.ndarray:
        """(M,) uint32 hit counts of the chunk's voxels."""
        ch = self._chunk(key)
        return np.zeros(0, dtype=np.uint32) if ch is None else ch.counts.copy()

    def indices(self) -> np.ndarray:
        """(N, 3) int64 indices of every occupied voxel."""
        if not self._chunks:
            return np.zeros((0, 3), dtype=np.int64)
        return np.concatenate([self.chunk_indices(self._unpack_chunk(pid)) for pid in self._chunks])

    def points(self) -> np.ndarray:
        """(N, 3) float32 centres of every occupied voxel."""
        if not self._chunks:
            return _EMPTY_POINTS.copy()
        return np.concatenate([self.chunk_points(self._unpack_chunk(pid)) for pid in self._chunks])

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: does each point fall in an occupied voxel?"""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(p), dtype=bool)
        if len(p) == 0 or not self._chunks:
            return out
        key, ok = self._keys(p)
        where = np.arange(len(p)) if ok is None else np.flatnonzero(ok)
        pid = key >> self._bits_local
        lid = (key & self._lmask).astype(np.int32)
        order = np.argsort(pid, kind="stable")
        spid = pid[order]
        edges = np.flatnonzero(spid[1:] != spid[:-1]) + 1
        for a, b in zip(np.concatenate(([0], edges)).tolist(), np.concatenate((edges, [spid.size])).tolist()):
            ch = self._chunks.get(int(spid[a]))
            if ch is None:
                continue
            sel = order[a:b]
            pos = np.minimum(np.searchsorted(ch.keys, lid[sel]), ch.keys.size - 1)
            out[where[sel]] = ch.keys[pos] == lid[sel]
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(min xyz, max xyz) of the occupied voxels' cubes (float64), or None when empty."""
        if not self._chunks:
            return None
        lo = np.full(3, np.iinfo(np.int64).max)
        hi = np.full(3, np.iinfo(np.int64).min)
        for pid, ch in self._chunks.items():
            base = np.asarray(self._unpack_chunk(pid), dtype=np.int64) * self.k
            np.minimum(lo, base + ch.bounds[0], out=lo)
            np.maximum(hi, base + ch.bounds[1], out=hi)
        return lo * self.voxel_size, (hi + 1) * self.voxel_size

    def memory_bytes(self) -> int:
        """Estimate of the bytes held: the per-voxel arrays plus a fixed overhead per chunk."""
        return self._bytes

    def __repr__(self) -> str:
        return (
            f"VoxelMap({len(self)} voxels of {self.voxel_size} m in {len(self._chunks)} chunks of "
            f"{self.chunk_size} m, {self.memory_bytes() / 1e6:.1f} MB)"
        )
