"""Several point sources, attenuated through the site model, each with its 95 % region.

The model (robot_agent.model.detector and robot_agent.sim.gamma: the simulator's own equations)
    Sources k = 1..K of activity A_k (Bq) at s_k; reading i (live time t_i, detector p_i,
    boresight b_i) expects

        mu_i = t_i (b + sum_k A_k C_ik),   C_ik = response(p_i, b_i, s_k, 1 Bq) T_i(s_k)

    with T_i(s) = exp(-sum_m mu_m L_m(p_i -> s)) the transmission through the site model
    (groundstation.mapping.attenuation: the world's solids and materials) and b the known
    background. Without a site model T = 1 and ``attenuation`` is False on the estimate: a shielded
    source then looks weaker than it is and is pulled towards its open side. Dead time is carried
    by the live time, as in groundstation.mapping.gamma.

Transmission cache
    A search evaluates thousands of candidates against up to 2000 readings. The readings of one
    stop share their detector position to within the pan head's 5 cm, so the lattice columns take
    T from the mean position of the readings' ``group_cell_m`` (0.1 m) cell: G groups x M
    candidates rays instead of N x M (G ~ 5 per stop). The fitted sources' own columns (the
    likelihood the orders are compared by, and the base the next search starts from) use every
    reading's own ray.

Model building (greedy, sequential)
    k = 0 is background only. For k = 1..``max_sources``: with the k - 1 sources fixed
    (base r_i = b + their rates), the new source is the best candidate of a coarse-to-fine lattice
    search over the volume (as groundstation.mapping.gamma: the profile likelihood, maximised over
    its activity by Newton, at each candidate). Then every source in turn is searched again over
    the whole volume with the others fixed (a source placed between two true ones when it was
    alone moves to one of them), polished off the lattice by a compass search (steps from half the
    lattice spacing down to ``polish_min_step_m``), and all activities re-fitted jointly (Poisson
    ML, A >= 0, projected Newton); ``refine_rounds`` rounds. A source is added only if it raises
    2 log L by ``min_significance`` (25) or more.

    The order is chosen by BIC = -2 log L + 4 k ln n (three coordinates and an activity per source,
    n readings after merging). ``bic`` and ``log_likelihoods`` hold every order fitted.

95 % region of each source
    The profile likelihood of that source's position with the others held at their fit:
    candidates c with 2 (L_fit - L_j(c)) <= 7.81 (chi2, 3 dof), L_j(c) maximised over A_j only;
    found by the same coarse-to-fine descent in a box around the source (grown when the region
    reaches its side), down to ``min_spacing`` while it has fewer than ``min_region_points``.
    The fields are those of groundstation.mapping.gamma.SourceEstimate; ``significance`` is
    2 (L_fit - L without that source, the others' activities re-fitted).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from groundstation.mapping.dose import dose_rates
from groundstation.mapping.gamma import (
    CHI2_3DOF_95,
    Descent,
    GammaArrays,
    GammaLayer,
    SourceEstimate,
    SourceEstimator,
    lattice_lookup,
    newton_activities,
)
from robot_agent.description import RobotDescription
from robot_agent.model.detector import response

PARAMS_PER_SOURCE = 4  # x, y, z, activity
_DIRS = np.vstack((np.eye(3), -np.eye(3)))


@dataclass(frozen=True)
class SourcesEstimate:
    """The chosen number of sources (strongest first), how the orders compared, and the dose layer."""

    sources: tuple[SourceEstimate, ...]
    model_order: int
    bic: tuple[float, ...]  # BIC of k = 0, 1, ... sources, as far as they were fitted
    log_likelihoods: tuple[float, ...]  # full Poisson log L of each order
    attenuation: bool  # a site model attenuated the rays; False: free space
    site: str  # what the site model is ("" without one)
    n_readings: int
    background_cps: float
    n_candidates: int  # lattice candidates evaluated
    elapsed_s: float
    dose_points: np.ndarray | None = None  # (P, 3) float32 map surface points (groundstation.mapping.dose)
    dose_usv_h: np.ndarray | None = None  # (P,) modelled H*(10) rate there, uSv/h

    def __len__(self) -> int:
        return len(self.sources)


class _Model:
    """The readings, their transmission groups and the cached lattice columns (module doc)."""

    def __init__(self, est: SourcesEstimator, a: GammaArrays, unit: float) -> None:
        self.est, self.a, self.unit = est, a, unit
        self.t = a.live_time_s
        n = a.counts.astype(float)
        self.pos = n > 0
        self.npos = n[self.pos]
        self.n_total = float(self.npos.sum())
        q = np.floor(a.positions / est.group_cell_m).astype(np.int64)
        _, inv = np.unique(q, axis=0, return_inverse=True)
        self.group_of = inv.reshape(-1)
        cnt = np.bincount(self.group_of).astype(float)
        sums = [np.bincount(self.group_of, a.positions[:, c]) for c in range(3)]
        self.group_pos = np.column_stack(sums) / cnt[:, None]
        self.keys = np.zeros(0, dtype=np.int64)
        self.slots = np.zeros(0, dtype=np.int64)
        self._cp = np.zeros((256, int(self.pos.sum())))
        self._g = np.zeros(256)
        self.size = 0

    def columns(self, pts: np.ndarray, exact: bool = False) -> np.ndarray:
        """(M, N) C: counts/s per Bq at each reading from a source at each point, attenuated."""
        c = np.asarray(pts, dtype=float).reshape(-1, 3)
        a, est = self.a, self.est
        rel = (a.positions[None, :, :] - c[:, None, :]).reshape(-1, 3)
        bore = np.broadcast_to(a.boresights[None, :, :], (len(c), len(a), 3)).reshape(-1, 3)
        g = response(rel, bore, np.zeros(3), 1.0, params=est.params).reshape(len(c), len(a))
        site = est.site
        if site is not None:
            if exact:
                p0 = np.broadcast_to(a.positions[None], (len(c), len(a), 3)).reshape(-1, 3)
                tr = site.transmission(p0, np.repeat(c, len(a), axis=0)).reshape(len(c), len(a))
            else:
                ng = len(self.group_pos)
                p0 = np.broadcast_to(self.group_pos[None], (len(c), ng, 3)).reshape(-1, 3)
                tr = site.transmission(p0, np.repeat(c, ng, axis=0)).reshape(len(c), ng)[:, self.group_of]
            g *= tr
        return g

    def lattice(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C at the readings with counts (M, N+), sum_i C_i t_i (M,)) of lattice points, cached."""
        k, where, miss = lattice_lookup(self.keys, pts, self.unit)
        if miss.size:
            mk, first = np.unique(k[miss], return_index=True)
            block = max(1, (1 << 17) // max(len(self.a), 1))
            new_cp, new_g = [], []
            for i in range(0, len(mk), block):
                cols = self.columns(pts[miss[first[i:i + block]]])
                new_cp.append(cols[:, self.pos])
                new_g.append(cols @ self.t)
            cp, gs = np.vstack(new_cp), np.concatenate(new_g)
            need = self.size + len(mk)
            if need > len(self._g):
                cap = max(need, 2 * len(self._g))
                self._cp = np.vstack((self._cp[: self.size], np.zeros((cap - self.size, self._cp.shape[1]))))
                self._g = np.concatenate((self._g[: self.size], np.zeros(cap - self.size)))
            self._cp[self.size:need] = cp
            self._g[self.size:need] = gs
            keys = np.concatenate((self.keys, mk))
            slots = np.concatenate((self.slots, np.arange(self.size, need)))
            order = np.argsort(keys, kind="stable")
            self.keys, self.slots, self.size = keys[order], slots[order], need
            where = np.searchsorted(self.keys, k)
        s = self.slots[where]
        return self._cp[s], self._g[s]


@dataclass
class _Fit:
    positions: np.ndarray  # (k, 3)
    activities: np.ndarray  # (k,)
    columns: np.ndarray  # (k, N) exact
    log_l: float  # up to the data constant


class SourcesEstimator:
    """Greedy multi-source maximum likelihood with attenuation through a site model (module doc)."""

    def __init__(
        self,
        desc: RobotDescription,
        site: Any | None = None,
        *,
        max_sources: int = 3,
        group_cell_m: float = 0.1,
        refine_rounds: int = 2,
        polish_min_step_m: float = 0.01,
        **lattice: Any,
    ) -> None:
        self.lattice = SourceEstimator(desc, **lattice)  # the lattice, volume and thresholds
        self.params = self.lattice.params
        self.background_cps = self.lattice.background_cps
        self.site = site
        self.max_sources = int(max_sources)
        self.group_cell_m = float(group_cell_m)
        self.refine_rounds = int(refine_rounds)
        self.polish_min_step_m = float(polish_min_step_m)

    # -- likelihoods --------------------------------------------------------------------------

    def _profile(self, m: _Model, cp: np.ndarray, big_g: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(log L, A) maximised over A >= 0 for a new source at each of M columns, given the base
        rate (counts/s) of the background and the fixed sources; log L without the data constant."""
        bp = base[m.pos]
        npos = m.npos
        base_t = float(m.t @ base)
        base_l = float(npos @ np.log(bp)) - base_t
        slope0 = cp @ (npos / bp) - big_g
        live = (slope0 > 0) & (big_g > 0)
        excess = max(m.n_total - base_t, 0.0)
        act = np.where(live, excess / np.where(big_g > 0, big_g, 1.0), 0.0)
        # start no lower than one Newton step from 0 (a strong base leaves the moment estimate at 0)
        s2_0 = (cp * cp) @ (npos / (bp * bp))
        act = np.where(live, np.maximum(act, slope0 / np.maximum(s2_0, 1e-300)), 0.0)
        todo = np.flatnonzero(live)
        act = newton_activities(cp, npos, big_g, bp, act, todo, self.lattice.newton_iterations + 4, 1e-7)
        log_l = np.log(act[:, None] * cp + bp) @ npos - act * big_g - base_t
        return np.where(live, log_l, base_l), act

    def _log_l(self, m: _Model, rate: np.ndarray) -> float:
        return float(m.npos @ np.log(rate[m.pos]) - m.t @ rate)

    def _fit_activities(self, m: _Model, cols: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, float]:
        """Joint Poisson ML of the activities (A >= 0) for fixed columns: projected Newton."""
        b = self.background_cps
        act = np.maximum(np.asarray(start, dtype=float).copy(), 0.0)
        cp = cols[:, m.pos]
        g = cols @ m.t
        npos = m.npos

        def f(x: np.ndarray) -> float:
            return float(npos @ np.log(b + x @ cp) - x @ g)

        cur = f(act)
        for _ in range(50):
            r = b + act @ cp
            grad = cp @ (npos / r) - g
            free = (act > 0) | (grad > 0)
            if not free.any():
                break
            w = npos / (r * r)
            hess = (cp[free] * w) @ cp[free].T
            try:
                step_f = np.linalg.solve(hess + 1e-12 * np.trace(hess) * np.eye(len(hess)), grad[free])
            except np.linalg.LinAlgError:
                break
            step = np.zeros_like(act)
            step[free] = step_f
            lam, improved = 1.0, False
            while lam > 1e-6:
                trial = np.maximum(act + lam * step, 0.0)
                ft = f(trial)
                if ft >= cur:
                    improved = ft > cur + 1e-10 * max(abs(cur), 1.0)
                    act, cur = trial, ft
                    break
                lam *= 0.5
            if not improved:
                break
        return act, cur - float(m.t.sum()) * b

    # -- searches -----------------------------------------------------------------------------

    def _descend(self, m: _Model, base: np.ndarray, v_lo: np.ndarray, v_hi: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, h0: float, s: float, ref_l: float | None = None) -> Descent:
        """Coarse-to-fine lattice search for one source given the base: the single estimator's
        descent (SourceEstimator.descend) on this model's profile."""
        return self.lattice.descend(lambda pts: self._profile(m, *m.lattice(pts), base),
                                    v_lo, v_hi, lo, hi, h0, s, ref_l)

    def _polish(self, m: _Model, base: np.ndarray, p: np.ndarray, l_p: float, step: float,
                v_lo: np.ndarray, v_hi: np.ndarray) -> np.ndarray:
        """Compass search off the lattice for one source given the base (grouped columns)."""
        p = p.copy()
        while step >= self.polish_min_step_m * (1 - 1e-9):
            probes = np.clip(p + step * _DIRS, v_lo, v_hi)
            cols = m.columns(probes)
            log_l, _ = self._profile(m, cols[:, m.pos], cols @ m.t, base)
            i = int(np.argmax(log_l))
            if float(log_l[i]) > l_p + 1e-9:
                p, l_p = probes[i].copy(), float(log_l[i])
            else:
                step /= 2.0
        return p

    # -- the estimate -------------------------------------------------------------------------

    def estimate(self, layer: GammaLayer | GammaArrays, voxel_map: Any | None = None,
                 max_readings: int = 2000) -> SourcesEstimate | None:
        """Sources from the readings (a GammaLayer or GammaArrays), or None for fewer than
        ``min_readings``; ``voxel_map`` is read for its bounds() only."""
        t_start = time.perf_counter()
        est = self.lattice
        setup = est.setup(layer, voxel_map, max_readings)
        if setup is None:
            return None
        a, v_lo, v_hi, s, unit, big = setup
        m = _Model(self, a, unit)
        b = self.background_cps
        n = len(a)
        penalty = PARAMS_PER_SOURCE * math.log(n)

        empty = np.zeros((0, len(a)))
        fits = [_Fit(np.zeros((0, 3)), np.zeros(0), empty, self._log_l(m, np.full(n, b)))]
        for k in range(1, self.max_sources + 1):
            prev = fits[-1]
            base = b + prev.activities @ prev.columns
            found = self._descend(m, base, v_lo, v_hi, v_lo, v_hi, big, s)
            if not (found.act > 0 and 2.0 * (found.log_l - prev.log_l) >= est.min_significance):
                break
            pos = np.vstack((prev.positions, found.pos))
            act = np.append(prev.activities, found.act)
            fit = self._refine(m, pos, act, v_lo, v_hi, big, s, k)
            if 2.0 * (fit.log_l - prev.log_l) < est.min_significance:
                break
            fits.append(fit)

        const = self._constant(m)
        log_ls = tuple(f.log_l + const for f in fits)
        bic = tuple(-2.0 * ll + penalty * k for k, ll in enumerate(log_ls))
        order = int(np.argmin(bic))
        fit = fits[order]
        sources = [self._source(m, fit, j, v_lo, v_hi, s, const) for j in range(order)]
        sources.sort(key=lambda e: -e.activity_bq)
        elapsed = time.perf_counter() - t_start
        sources = [_with_elapsed(e, elapsed) for e in sources]
        return SourcesEstimate(
            sources=tuple(sources), model_order=order, bic=bic, log_likelihoods=log_ls,
            attenuation=self.site is not None, site=repr(self.site) if self.site is not None else "",
            n_readings=n, background_cps=b, n_candidates=m.size, elapsed_s=elapsed,
        )

    def _refine(self, m: _Model, pos: np.ndarray, act: np.ndarray, v_lo: np.ndarray, v_hi: np.ndarray,
                big: float, s: float, k: int) -> _Fit:
        """Every source in turn: searched again with the others fixed, polished, activities re-fitted."""
        cols = m.columns(pos, exact=True)
        act, log_l = self._fit_activities(m, cols, act)
        for _ in range(self.refine_rounds):
            start_l = log_l
            for j in range(k):
                others = np.arange(k) != j
                base = self.background_cps + act[others] @ cols[others]
                if k > 1:
                    found = self._descend(m, base, v_lo, v_hi, v_lo, v_hi, big, s)
                    cand = found.pos
                else:
                    cand = pos[j]
                cp = m.columns(cand[None, :])
                l_c, _ = self._profile(m, cp[:, m.pos], cp @ m.t, base)
                p = self._polish(m, base, cand, float(l_c[0]), s / 2.0, v_lo, v_hi)
                trial_pos = pos.copy()
                trial_pos[j] = p
                trial_cols = cols.copy()
                trial_cols[j] = m.columns(p[None, :], exact=True)[0]
                trial_act, trial_l = self._fit_activities(m, trial_cols, act)
                if trial_l > log_l:
                    pos, cols, act, log_l = trial_pos, trial_cols, trial_act, trial_l
            if log_l - start_l < 0.05:
                break
        return _Fit(pos, act, cols, log_l)

    def _constant(self, m: _Model) -> float:
        """The source-free part of log L: sum n log t - sum log n!."""
        n = m.a.counts
        vals, mult = np.unique(n, return_counts=True)
        lgam = sum(math.lgamma(float(v) + 1.0) * int(c) for v, c in zip(vals, mult))
        return float(m.npos @ np.log(m.t[m.pos])) - lgam

    def _source(self, m: _Model, fit: _Fit, j: int, v_lo: np.ndarray, v_hi: np.ndarray, s: float,
                const: float) -> SourceEstimate:
        """Source j of the fit with its 95 % region (module doc)."""
        est = self.lattice
        k = len(fit.activities)
        others = np.arange(k) != j
        base = self.background_cps + fit.activities[others] @ fit.columns[others]
        p = fit.positions[j]
        lo, hi = np.maximum(p - 2 * s, v_lo), np.minimum(p + 2 * s, v_hi)
        found = self._descend(m, base, v_lo, v_hi, lo, hi, s, s, ref_l=fit.log_l)
        pts, level_l, h = found.pts, found.level_l, found.h
        inside = 2.0 * (max(fit.log_l, found.log_l) - level_l) <= CHI2_3DOF_95
        region = pts[inside] if inside.any() else p[None, :]
        cov = np.cov(region.T, bias=True).reshape(3, 3) if len(region) > 1 else np.zeros((3, 3))
        cov = cov + np.eye(3) * h * h / 12.0
        pick = np.unique(np.linspace(0, len(region) - 1, min(len(region), est.region_max_points)).round().astype(int))
        # the activities' covariance from the expected Fisher information at the fit
        rate = self.background_cps + fit.activities @ fit.columns
        fisher = (fit.columns * (m.t / rate)) @ fit.columns.T
        try:
            var = float(np.linalg.inv(fisher)[j, j])
        except np.linalg.LinAlgError:
            var = math.inf
        if k > 1:
            _, without = self._fit_activities(m, fit.columns[others], fit.activities[others])
        else:
            without = self._log_l(m, np.full(len(m.a), self.background_cps))
        return SourceEstimate(
            position=p.copy(),
            activity_bq=float(fit.activities[j]),
            std_xyz=np.sqrt(np.diag(cov)),
            region_points=region[pick],
            log_likelihood=fit.log_l + const,
            n_readings=len(m.a),
            region_count=len(region),
            region_min=np.minimum(region.min(axis=0) - h / 2, p),
            region_max=np.maximum(region.max(axis=0) + h / 2, p),
            covariance=cov,
            activity_std_bq=math.sqrt(var) if var > 0 else math.inf,
            significance=2.0 * (fit.log_l - without),
            background_cps=self.background_cps,
            spacing_m=h,
            n_candidates=m.size,
            region_truncated=bool(found.truncated),
        )


    def with_dose(self, estimate: SourcesEstimate, points: np.ndarray) -> SourcesEstimate:
        """The estimate with its dose-rate layer at the given surface points (groundstation.mapping.dose)."""
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        pos = np.array([e.position for e in estimate.sources]).reshape(-1, 3)
        act = np.array([e.activity_bq for e in estimate.sources])
        return replace(estimate, dose_points=pts, dose_usv_h=dose_rates(pts, pos, act, self.site))


def _with_elapsed(e: SourceEstimate, elapsed: float) -> SourceEstimate:
    return replace(e, elapsed_s=elapsed)
