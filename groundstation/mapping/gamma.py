"""Gamma readings and a maximum-likelihood estimate of one point source.

Readings
    :class:`GammaReading` is one mirrax_msgs/GammaCounts: counts over an interval, its live time,
    and the detector pose in odom (position, boresight = the pose's +x). :class:`GammaLayer` keeps
    the last ``capacity`` of them in ring buffers and gives them back as arrays.

The model (robot_agent.model.detector, the simulator's own equations)
    For a source of activity A (Bq) at s, reading i of live time t_i expects

        mu_i = (A g_i(s) + b) t_i,     g_i(s) = response(p_i, b_i, s, 1 Bq)   (counts/s per Bq)

    with b the background (counts/s). Dead time: the detector reports its live time (the interval
    less the dead time of the recorded events), and counts / live time estimates the true rate,
    so the live time carries the dead time and recorded_rate is not applied again (for the
    GR1's 10 us it is a 1 % effect only above 1000 counts/s). Attenuation is ignored: the LiDAR
    map sees surfaces, not what they are made of or how thick they are, so a shielded source
    looks weaker than it is, and its estimate is pulled towards the unshielded side (and the
    activity is the *apparent* free-space activity). The collimator's angular response is
    modelled, so a sweep of the pan gives a bearing as well as the 1 / r^2 falloff.

Estimation
    log L(A, s) = sum_i n_i log mu_i - mu_i - log n_i!  is concave in A for each s: the profile
    max over A >= 0 comes from a few Newton steps from the moment estimate, for all candidates at
    once; f'(0) <= 0 means A = 0 exactly. Candidates: a lattice at ``spacing`` (0.2 m) aligned to
    multiples of it, over the map's occupied volume (VoxelMap.bounds()) with z clipped to
    ``z_range`` (0 to 1.5 m: sources sit on the floor or on what stands on it); with no map, over
    the detector positions' bounding box grown by ``unmapped_margin_m``. If that lattice has more
    than ``max_candidates`` points its spacing grows to fit.

    Evaluating the model for 2000 readings at 20k candidates (4e7 pairs, ~75 ns a pair in
    ``response``) would take seconds, so the search is coarse to fine on nested lattices: first
    the lattice at S * spacing (S a power of two: at most ``coarse_candidates``, ~300), then
    levels of half the spacing each, every one over the box around what the last level kept
    (2 (L_max - L) <= ``coarse_keep`` = 20 while coarser than ``spacing``, the 95 % region after)
    grown by the last spacing, and grown again (up to twice) when the region reaches a side of
    its box. It goes down to ``spacing`` and then on, halving, while the 95 % region has fewer
    than ``min_region_points`` (8) candidates, to ``min_spacing`` (5 cm): a strong source's
    region is smaller than the 0.2 m lattice, and a region of one point says nothing about its
    shape. A box that would need more than ``max_refine`` candidates ends the descent (a weak
    source: its region stands at the last level's spacing). Each candidate is evaluated once.
    Typically 400-1000 candidates: 0.1-0.2 s for 2000 readings.

    The 95 % region is the set of candidates of the last level with 2 (L_max - L) <= 7.81
    (chi2, 3 dof), all at one spacing h: ``std_xyz`` and ``covariance`` are theirs with h^2 / 12
    added per axis (the lattice's own resolution), ``region_min`` / ``region_max`` their bounding
    box grown by h / 2, ``region_count`` their number, ``region_points`` up to 500 of them.

    None is returned for fewer than ``min_readings`` readings, or when the best source explains
    the counts no better than background alone: 2 (L_best - L_background) < ``min_significance``
    (25: a 5-sigma-like bar that also covers the look-elsewhere effect of ~1e4 candidates).

    More than ``max_readings`` readings: consecutive readings are merged in groups of up to four
    (summed counts and live times, mean pose: 10 Hz readings 0.1 s apart barely move), then the
    groups are thinned evenly. The background b is known: ``background_cps``, by default the
    description's [sensors.gamma] background_cps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.detector import DetectorParams, GammaReading, response

CHI2_3DOF_95 = 7.814727903251178  # chi2.ppf(0.95, 3)


# ---------------------------------------------------------------------------------------------
# Readings


@dataclass(frozen=True, slots=True)
class GammaArrays:
    """Readings as arrays, oldest first."""

    stamps: np.ndarray  # (N,)
    counts: np.ndarray  # (N,) int64
    live_time_s: np.ndarray  # (N,)
    interval_s: np.ndarray  # (N,)
    positions: np.ndarray  # (N, 3)
    boresights: np.ndarray  # (N, 3)

    def __len__(self) -> int:
        return int(self.stamps.size)

    def rates(self) -> np.ndarray:
        """counts / live time (counts/s), 0 where the live time is not positive."""
        live = self.live_time_s
        return np.where(live > 0, self.counts / np.where(live > 0, live, 1.0), 0.0)

    def select(self, idx: np.ndarray | slice) -> GammaArrays:
        return GammaArrays(
            self.stamps[idx], self.counts[idx], self.live_time_s[idx], self.interval_s[idx],
            self.positions[idx], self.boresights[idx],
        )


class GammaLayer:
    """The last ``capacity`` gamma readings, in ring buffers (bounded memory). The buffers grow,
    doubling, up to ``capacity``: an export keeps room for 55 h of readings, and reserving it
    up front (100 MB of zeros) cost a 60 s mission's export a tenth of its time."""

    FIRST_ROOM = 4096

    def __init__(self, capacity: int = 20_000) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = int(capacity)
        self._next = 0  # total appended; the slot of reading j is j % capacity
        self.version = 0
        self._buffers = self._empty(min(self.capacity, self.FIRST_ROOM))

    @staticmethod
    def _empty(room: int) -> tuple[np.ndarray, ...]:
        return (np.zeros(room), np.zeros(room, dtype=np.int64), np.zeros(room), np.zeros(room),
                np.zeros((room, 3)), np.zeros((room, 3)))

    @property
    def _buffers(self) -> tuple[np.ndarray, ...]:
        return self._stamps, self._counts, self._live, self._interval, self._pos, self._bore

    @_buffers.setter
    def _buffers(self, bufs: tuple[np.ndarray, ...]) -> None:
        self._stamps, self._counts, self._live, self._interval, self._pos, self._bore = bufs

    def _grow(self) -> None:
        """Twice the room (at most ``capacity``), the readings so far kept: called when full, before
        the ring has wrapped, so they are the first ``_next`` slots."""
        bufs = self._empty(min(self.capacity, 2 * len(self._stamps)))
        for new, old in zip(bufs, self._buffers, strict=True):
            new[: self._next] = old[: self._next]
        self._buffers = bufs

    def __len__(self) -> int:
        return min(self._next, self.capacity)

    @property
    def total(self) -> int:
        """Readings appended since the start (dropped ones included)."""
        return self._next

    def append(self, r: GammaReading) -> None:
        self.add(r.stamp, r.counts, r.live_time_s, r.interval_s, r.position, r.boresight)

    def add(
        self, stamp: float, counts: int, live_time_s: float, interval_s: float,
        position: Iterable[float], boresight: Iterable[float],
    ) -> None:
        """One reading by fields; the boresight is normalised (a zero one is refused)."""
        p = np.asarray(position, dtype=float).reshape(3)
        b = np.asarray(boresight, dtype=float).reshape(3)
        nb = float(np.linalg.norm(b))
        if not (nb > 0 and np.all(np.isfinite(p)) and math.isfinite(nb)):
            raise ValueError("a gamma reading needs a finite position and a non-zero boresight")
        if self._next == len(self._stamps) < self.capacity:
            self._grow()
        i = self._next % self.capacity
        self._stamps[i] = stamp
        self._counts[i] = int(counts)
        self._live[i] = live_time_s
        self._interval[i] = interval_s
        self._pos[i] = p
        self._bore[i] = b / nb
        self._next += 1
        self.version += 1

    def extend(self, readings: Iterable[GammaReading]) -> None:
        for r in readings:
            self.append(r)

    def clear(self) -> None:
        self._next = 0
        self.version += 1

    def _order(self) -> np.ndarray | slice:
        n = len(self)
        if self._next <= self.capacity:
            return slice(0, n)
        start = self._next % self.capacity
        return np.concatenate((np.arange(start, self.capacity), np.arange(0, start)))

    def arrays(self) -> GammaArrays:
        """Copies of the readings held, oldest first."""
        o = self._order()
        return GammaArrays(
            self._stamps[o].copy(), self._counts[o].copy(), self._live[o].copy(),
            self._interval[o].copy(), self._pos[o].copy(), self._bore[o].copy(),
        )

    def rates(self) -> np.ndarray:
        """counts / live time (counts/s) of each reading, oldest first."""
        return self.arrays().rates()


def reduce_readings(a: GammaArrays, max_readings: int, max_group: int = 4) -> GammaArrays:
    """At most max_readings: merge runs of up to max_group consecutive readings, then thin."""
    n = len(a)
    if n <= max_readings:
        return a
    k = min(max_group, math.ceil(n / max_readings))
    if k > 1:
        g = np.arange(n) // k
        m = int(g[-1]) + 1
        starts = np.arange(0, n, k)
        cnt = np.bincount(g, minlength=m).astype(float)
        pos = np.column_stack([np.bincount(g, a.positions[:, c], m) for c in range(3)]) / cnt[:, None]
        bore = np.column_stack([np.bincount(g, a.boresights[:, c], m) for c in range(3)])
        nb = np.linalg.norm(bore, axis=1)
        bad = nb == 0  # opposite boresights cancel: keep the first one's
        bore[bad] = a.boresights[starts[bad]]
        nb[bad] = 1.0
        a = GammaArrays(
            np.maximum.reduceat(a.stamps, starts),
            np.add.reduceat(a.counts, starts),
            np.add.reduceat(a.live_time_s, starts),
            np.add.reduceat(a.interval_s, starts),
            pos,
            bore / nb[:, None],
        )
    if len(a) > max_readings:
        a = a.select(np.unique(np.linspace(0, len(a) - 1, max_readings).round().astype(int)))
    return a


# ---------------------------------------------------------------------------------------------
# Estimation


@dataclass(frozen=True)
class SourceEstimate:
    """The best single point source and its 95 % region."""

    position: np.ndarray  # (3,) odom
    activity_bq: float  # apparent (free-space) activity
    std_xyz: np.ndarray  # (3,) of the 95 % region
    region_points: np.ndarray  # (K, 3) region candidates, at most 500 (evenly thinned)
    log_likelihood: float  # full Poisson log-likelihood at the best candidate
    n_readings: int  # readings used (after merging)
    region_count: int = 0  # candidates in the 95 % region (before thinning)
    region_min: np.ndarray = field(default_factory=lambda: np.zeros(3))  # region bounding box
    region_max: np.ndarray = field(default_factory=lambda: np.zeros(3))
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    activity_std_bq: float = 0.0  # from the curvature of log L in A at the best candidate
    significance: float = 0.0  # 2 (L_best - L_background only)
    background_cps: float = 0.0
    spacing_m: float = 0.0  # lattice spacing of the region
    n_candidates: int = 0  # candidates evaluated
    region_truncated: bool = False  # the region reached the refined box's side
    elapsed_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Descent:
    """What :meth:`SourceEstimator.descend` found: the best point, and its last level."""

    pos: np.ndarray  # (3,) the best candidate of every level
    act: float  # its activity
    log_l: float  # its log L (up to the constant)
    pts: np.ndarray  # (M, 3) the last level's candidates
    level_l: np.ndarray  # (M,) their log L
    h: float  # the last level's spacing
    truncated: bool  # the last level's 95 % region reached its box's side


def grid(lo: np.ndarray, hi: np.ndarray, h: float) -> np.ndarray:
    """(M, 3) points at the multiples of h inside [lo, hi] per axis (the middle where none is)."""
    axes = []
    for a in range(3):
        i0, i1 = math.ceil(lo[a] / h - 1e-9), math.floor(hi[a] / h + 1e-9)
        axes.append(np.arange(i0, i1 + 1) * h if i1 >= i0 else np.array([(lo[a] + hi[a]) / 2]))
    g = np.meshgrid(*axes, indexing="ij")
    return np.column_stack([x.ravel() for x in g])


def grid_count(lo: np.ndarray, hi: np.ndarray, h: float) -> int:
    n = 1
    for a in range(3):
        n *= max(1, math.floor(hi[a] / h + 1e-9) - math.ceil(lo[a] / h - 1e-9) + 1)
    return n


def newton_activities(cp: np.ndarray, npos: np.ndarray, big_g: np.ndarray, bp: float | np.ndarray,
                      act: np.ndarray, todo: np.ndarray, iterations: int, rtol: float) -> np.ndarray:
    """Newton steps in A on f(A) = sum_i n_i log(A c_i + b_i) - A G, concave, for the candidates
    ``todo`` (rows of cp: c at the readings with counts npos; big_g: G; bp: b there, or a scalar),
    from ``act`` (updated in place and returned). A step to A <= 0 halves A instead; a candidate
    stops once its step is below rtol max(A, 1)."""
    for _ in range(iterations):
        if todo.size == 0:
            break
        c = cp[todo]
        q = c / (act[todo, None] * c + bp)
        s1 = q @ npos
        s2 = (q * q) @ npos
        new = act[todo] + (s1 - big_g[todo]) / np.maximum(s2, 1e-300)
        new = np.where(new > 0, new, 0.5 * act[todo])  # concave: halve towards 0 instead
        moved = np.abs(new - act[todo]) > rtol * np.maximum(new, 1.0)
        act[todo] = new
        todo = todo[moved]
    return act


def lattice_lookup(keys: np.ndarray, pts: np.ndarray, unit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(key of each point, its index in the sorted ``keys``, indices of the points not there):
    a cache's look-up of lattice points, keyed by their multiples of ``unit`` (21 bits an axis)."""
    q = np.rint(pts / unit).astype(np.int64) + (1 << 20)
    k = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]
    where = np.searchsorted(keys, k)
    have = keys[np.minimum(where, keys.size - 1)] == k if keys.size else np.zeros(k.size, bool)
    return k, where, np.flatnonzero(~have)


class _Evaluated:
    """Profile log L at lattice points, each evaluated once: the levels nest (each spacing is a
    power-of-two multiple of ``unit``) and a regrown box overlaps the last one."""

    def __init__(self, est: SourceEstimator, a: GammaArrays, unit: float) -> None:
        self.est, self.a, self.unit = est, a, unit
        self.keys = np.zeros(0, dtype=np.int64)
        self.log_l = np.zeros(0)
        self.act = np.zeros(0)

    @property
    def size(self) -> int:
        return int(self.keys.size)

    def get(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k, pos, miss = lattice_lookup(self.keys, pts, self.unit)
        if miss.size:
            mk, first = np.unique(k[miss], return_index=True)
            ml, ma = self.est.profile(self.a, pts[miss[first]])
            keys = np.concatenate((self.keys, mk))
            order = np.argsort(keys, kind="stable")
            self.keys = keys[order]
            self.log_l = np.concatenate((self.log_l, ml))[order]
            self.act = np.concatenate((self.act, ma))[order]
            pos = np.searchsorted(self.keys, k)
        return self.log_l[pos], self.act[pos]


class SourceEstimator:
    """Maximum likelihood of one point source over a lattice of candidates (module doc)."""

    def __init__(
        self,
        desc: RobotDescription,
        *,
        spacing: float = 0.2,
        z_range: tuple[float, float] = (0.0, 1.5),
        background_cps: float | None = None,
        min_readings: int = 20,
        min_significance: float = 25.0,
        max_candidates: int = 20_000,
        coarse_candidates: int = 300,
        coarse_keep: float = 20.0,
        max_refine: int = 800,
        min_region_points: int = 8,
        min_spacing: float = 0.05,
        unmapped_margin_m: float = 2.0,
        newton_iterations: int = 8,
        chunk_pairs: int = 1 << 17,
        region_max_points: int = 500,
    ) -> None:
        self.desc = desc
        self.params = DetectorParams.from_spec(desc.sensors.gamma)
        self.spacing = float(spacing)
        self.z_range = (float(z_range[0]), float(z_range[1]))
        b = self.params.background_cps if background_cps is None else float(background_cps)
        self.background_cps = max(b, 1e-6)  # log(A g + b) needs b > 0 where g underflows
        self.min_readings = int(min_readings)
        self.min_significance = float(min_significance)
        self.max_candidates = int(max_candidates)
        self.coarse_candidates = int(coarse_candidates)
        self.coarse_keep = float(coarse_keep)
        self.max_refine = int(max_refine)
        self.min_region_points = int(min_region_points)
        self.min_spacing = float(min_spacing)
        self.unmapped_margin_m = float(unmapped_margin_m)
        self.newton_iterations = int(newton_iterations)
        self.chunk_pairs = int(chunk_pairs)
        self.region_max_points = int(region_max_points)

    # -- the likelihood -----------------------------------------------------------------------

    def rates_per_bq(self, a: GammaArrays, candidates: np.ndarray) -> np.ndarray:
        """(M, N) g: counts/s per Bq at each reading from a source at each candidate.

        One call of robot_agent.model.detector.response for a block of pairs: the model depends only
        on the detector's position relative to the source, so the pairs go in as relative
        positions with the source at the origin."""
        c = np.asarray(candidates, dtype=float).reshape(-1, 3)
        rel = (a.positions[None, :, :] - c[:, None, :]).reshape(-1, 3)
        bore = np.broadcast_to(a.boresights[None, :, :], (len(c), len(a), 3)).reshape(-1, 3)
        return response(rel, bore, np.zeros(3), 1.0, params=self.params).reshape(len(c), len(a))

    def profile(self, a: GammaArrays, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(log L up to a constant, A) maximised over A >= 0, at each candidate (M,)."""
        c = np.asarray(candidates, dtype=float).reshape(-1, 3)
        n_read = len(a)
        block = max(1, self.chunk_pairs // max(n_read, 1))
        out_l = np.empty(len(c))
        out_a = np.empty(len(c))
        for i in range(0, len(c), block):
            g = self.rates_per_bq(a, c[i : i + block])
            out_l[i : i + block], out_a[i : i + block] = self._profile_block(g, a)
        return out_l, out_a

    def _profile_block(self, g: np.ndarray, a: GammaArrays) -> tuple[np.ndarray, np.ndarray]:
        b = self.background_cps
        t = a.live_time_s
        n = a.counts.astype(float)
        big_g = g @ t  # sum_i g_i t_i: d mu / dA
        pos = n > 0
        gp = np.ascontiguousarray(g[:, pos])
        npos = n[pos]
        n_tot = float(npos.sum())
        slope0 = (gp @ npos) / b - big_g  # f'(0)
        live = big_g > 0
        act = np.where(live, np.maximum(n_tot - b * float(t.sum()), 0.0) / np.where(live, big_g, 1.0), 0.0)
        act = np.where(slope0 > 0, np.maximum(act, 0.0), 0.0)
        todo = np.flatnonzero(slope0 > 0)
        act = newton_activities(gp, npos, big_g, b, act, todo, self.newton_iterations, 1e-9)
        log_l = np.log(act[:, None] * gp + b) @ npos - act * big_g
        return log_l, act

    def _constant(self, a: GammaArrays) -> float:
        """The candidate-free part of log L: sum n log t - b sum t - sum log n!."""
        n = a.counts
        pos = n > 0
        vals, mult = np.unique(n, return_counts=True)
        lgam = sum(math.lgamma(float(v) + 1.0) * int(m) for v, m in zip(vals, mult))
        return float(n[pos] @ np.log(a.live_time_s[pos])) - self.background_cps * float(a.live_time_s.sum()) - lgam

    def background_log_likelihood(self, a: GammaArrays) -> float:
        """log L with no source (up to the constant of :meth:`_constant`)."""
        n = a.counts.astype(float)
        return float(n @ np.full(len(n), math.log(self.background_cps)))

    # -- the candidates -----------------------------------------------------------------------

    def volume(self, a: GammaArrays, voxel_map: Any | None) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the candidate volume: the map's bounds (or the detector positions grown by
        unmapped_margin_m), z clipped to z_range."""
        bounds = voxel_map.bounds() if voxel_map is not None else None
        if bounds is None:
            lo = a.positions.min(axis=0) - self.unmapped_margin_m
            hi = a.positions.max(axis=0) + self.unmapped_margin_m
        else:
            lo, hi = np.array(bounds[0], dtype=float), np.array(bounds[1], dtype=float)
        z0, z1 = max(lo[2], self.z_range[0]), min(hi[2], self.z_range[1])
        if not z0 <= z1:
            z0, z1 = self.z_range
        lo[2], hi[2] = z0, z1
        return lo, hi

    def base_spacing(self, lo: np.ndarray, hi: np.ndarray) -> float:
        """``spacing``, grown if the lattice over the volume would exceed max_candidates."""
        s = self.spacing
        while (count := grid_count(lo, hi, s)) > self.max_candidates:
            s *= (count / self.max_candidates) ** (1.0 / 3.0) * 1.01
        return s

    def setup(self, layer: GammaLayer | GammaArrays, voxel_map: Any | None, max_readings: int
              ) -> tuple[GammaArrays, np.ndarray, np.ndarray, float, float, float] | None:
        """(readings, v_lo, v_hi, s, unit, big) of a search, or None for fewer than min_readings:
        the readings with live time, reduced to max_readings; the candidate volume; the lattice
        spacing s; unit = s / 2^k, k the fewest halvings that reach min_spacing (every level's
        points are multiples of it: the caches' key); level 0's spacing big = S s, S the
        smallest power of two giving <= coarse_candidates."""
        a = layer.arrays() if isinstance(layer, GammaLayer) else layer
        a = a.select(a.live_time_s > 0)
        if len(a) < self.min_readings:
            return None
        a = reduce_readings(a, max_readings)
        v_lo, v_hi = self.volume(a, voxel_map)
        s = self.base_spacing(v_lo, v_hi)
        unit = s / 2.0 ** max(0, math.ceil(math.log2(s / self.min_spacing) - 1e-9))
        big = s
        while grid_count(v_lo, v_hi, big) > self.coarse_candidates:
            big *= 2.0
        return a, v_lo, v_hi, s, unit, big

    def descend(self, evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], v_lo: np.ndarray,
                v_hi: np.ndarray, lo: np.ndarray, hi: np.ndarray, h0: float, s: float,
                ref_l: float | None = None) -> Descent:
        """The coarse-to-fine search (module doc) from the lattice at h0 over [lo, hi] inside the
        volume [v_lo, v_hi], ``s`` the base spacing; ``evaluate(points)`` gives (log L, A) at each.

        Each finer level halves the spacing over the box around what the last level kept
        (2 dL <= coarse_keep above s, the 95 % region below it) grown by the last spacing, and
        grown again (up to twice) if the region reaches a side: down to s, then on down while
        the 95 % region has fewer than min_region_points candidates, to min_spacing. dL is taken
        from the best log L so far, or from ``ref_l`` where that is higher (the region of one
        source of several, against the joint fit)."""
        pts = grid(lo, hi, h0)
        log_l, act = evaluate(pts)
        i = int(np.argmax(log_l))
        best_l, best_pos, best_act = float(log_l[i]), pts[i].copy(), float(act[i])
        h_prev, truncated = h0, False

        def ref() -> float:
            return best_l if ref_l is None else max(ref_l, best_l)

        while True:
            h = h_prev / 2.0
            if h < s * (1 - 1e-9):
                n_region = int((2.0 * (ref() - log_l) <= CHI2_3DOF_95).sum())
                if n_region >= self.min_region_points or h < self.min_spacing * (1 - 1e-9):
                    break
            threshold = self.coarse_keep if h_prev > s * (1 + 1e-9) else CHI2_3DOF_95
            keep = 2.0 * (ref() - log_l) <= threshold
            if not keep.any():
                keep = log_l >= best_l
            lo = np.maximum(pts[keep].min(axis=0) - h_prev, v_lo)
            hi = np.minimum(pts[keep].max(axis=0) + h_prev, v_hi)
            if grid_count(lo, hi, h) > self.max_refine:  # too wide to refine: the last level stands
                break
            for attempt in range(3):
                new_pts = grid(lo, hi, h)
                new_l, new_act = evaluate(new_pts)
                inside = 2.0 * (max(ref(), float(new_l.max())) - new_l) <= CHI2_3DOF_95
                if not inside.any():
                    inside = new_l >= new_l.max()
                r_lo, r_hi = new_pts[inside].min(axis=0), new_pts[inside].max(axis=0)
                edge_lo = (r_lo - h / 2 <= lo) & (lo > v_lo)
                edge_hi = (r_hi + h / 2 >= hi) & (hi < v_hi)
                truncated = bool(edge_lo.any() or edge_hi.any())
                if not truncated or attempt == 2:
                    break
                grow = (r_hi - r_lo) / 2.0 + h_prev
                lo = np.where(edge_lo, np.maximum(lo - grow, v_lo), lo)
                hi = np.where(edge_hi, np.minimum(hi + grow, v_hi), hi)
            pts, log_l, act = new_pts, new_l, new_act
            i = int(np.argmax(log_l))
            if float(log_l[i]) >= best_l:
                best_l, best_pos, best_act = float(log_l[i]), pts[i].copy(), float(act[i])
            h_prev = h
        return Descent(best_pos, best_act, best_l, pts, log_l, h_prev, truncated)

    # -- the estimate -------------------------------------------------------------------------

    def estimate(self, layer: GammaLayer | GammaArrays, voxel_map: Any | None = None,
                 max_readings: int = 2000) -> SourceEstimate | None:
        """The best single source from the layer's readings (a GammaLayer, or GammaArrays), or
        None (module doc). ``voxel_map`` is read for its bounds() only (a VoxelMap, or anything
        with that method), so it may run outside the map's lock on a copy of the bounds."""
        t_start = time.perf_counter()
        setup = self.setup(layer, voxel_map, max_readings)
        if setup is None:
            return None
        a, v_lo, v_hi, s, unit, big = setup
        cache = _Evaluated(self, a, unit)
        d = self.descend(cache.get, v_lo, v_hi, v_lo, v_hi, big, s)
        best_l, best_pos, best_act, pts, log_l, h_prev = d.log_l, d.pos, d.act, d.pts, d.level_l, d.h
        truncated = d.truncated
        n_eval = cache.size

        significance = 2.0 * (best_l - self.background_log_likelihood(a))
        a_best = best_act
        if not (a_best > 0 and significance >= self.min_significance):
            return None

        inside = 2.0 * (best_l - log_l) <= CHI2_3DOF_95
        region = pts[inside]
        if len(region) == 0:  # the best lies on an earlier, coarser level (not expected)
            region, h_prev = best_pos[None, :], big
        h = h_prev
        cov = np.cov(region.T, bias=True).reshape(3, 3) if len(region) > 1 else np.zeros((3, 3))
        cov = cov + np.eye(3) * h * h / 12.0
        pick = np.unique(np.linspace(0, len(region) - 1, min(len(region), self.region_max_points)).round().astype(int))

        g_best = self.rates_per_bq(a, best_pos)[0]
        mu_rate = a_best * g_best + self.background_cps
        fisher = float(np.sum(a.counts * g_best**2 / mu_rate**2))
        return SourceEstimate(
            position=best_pos,
            activity_bq=a_best,
            std_xyz=np.sqrt(np.diag(cov)),
            region_points=region[pick],
            log_likelihood=best_l + self._constant(a),
            n_readings=len(a),
            region_count=len(region),
            region_min=region.min(axis=0) - h / 2,
            region_max=region.max(axis=0) + h / 2,
            covariance=cov,
            activity_std_bq=1.0 / math.sqrt(fisher) if fisher > 0 else math.inf,
            significance=significance,
            background_cps=self.background_cps,
            spacing_m=h,
            n_candidates=n_eval,
            region_truncated=truncated,
            elapsed_s=time.perf_counter() - t_start,
        )
