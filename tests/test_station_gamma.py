"""Ground-station gamma layer and the single point-source estimator.

Readings are simulated here with the simulator's own detector equations
(robot_agent.sim.gamma.response, recorded_rate, Poisson counts with a fixed seed, live time less
the dead time of the recorded counts) from detector poses that robot_agent.model.frames gives for a
stop-and-sweep path around a source at a known position.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.mapping.gamma import (
    CHI2_3DOF_95,
    GammaLayer,
    GammaReading,
    SourceEstimator,
    grid_count,
    reduce_readings,
)
from groundstation.mapping.voxels import VoxelMap
from robot_agent.model import frames
from robot_agent.model.detector import DetectorParams, recorded_rate, response
from robot_agent.wire import messages as m

SOURCE = np.array([2.0, 1.0, 0.5])


def sweep_poses(desc, stops, pans=55, tilts_deg=(-20.0, 0.0, 20.0), lift_deg=45.0):
    """Detector (position, boresight) at each stop, sweeping the pan at each tilt."""
    out = []
    for x, y, th in stops:
        base = frames.base_in_odom(desc, x, y, th)
        for tilt in tilts_deg:
            for k in range(pans):
                pan = -math.pi + 2 * math.pi * (k + 0.5) / pans
                t = base @ frames.gamma_in_base(desc, math.radians(lift_deg), pan, math.radians(tilt))
                out.append((t[:3, 3].copy(), t[:3, 0].copy()))
    return out


def ring_stops(n=12, radius=2.0, centre=SOURCE):
    return [(centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a), a)
            for a in np.linspace(0, 2 * math.pi, n, endpoint=False)]


def simulate(desc, poses, source, activity_bq, seed=0):
    params = DetectorParams.from_spec(desc.sensors.gamma)
    rng = np.random.default_rng(seed)
    dt = 1.0 / desc.sensors.gamma.rate_hz
    p = np.array([a for a, _ in poses])
    b = np.array([c for _, c in poses])
    n = np.full(len(p), params.background_cps)
    if activity_bq > 0:
        n += response(p, b, source, activity_bq, params=params)
    counts = rng.poisson(recorded_rate(n, params.dead_time_s) * dt)
    layer = GammaLayer()
    for i in range(len(p)):
        layer.append(GammaReading(i * dt, int(counts[i]), dt - counts[i] * params.dead_time_s, dt, p[i], b[i]))
    return layer


def room_map(lo=(-1.0, -2.0, 0.0), hi=(5.0, 4.0, 2.5)) -> VoxelMap:
    vm = VoxelMap()
    vm.insert(np.array([lo, hi]))
    return vm


# ---------------------------------------------------------------------------------------------
# readings and the layer


def test_layer_is_a_bounded_ring_oldest_first():
    layer = GammaLayer(capacity=5)
    for i in range(8):
        layer.add(float(i), i, 0.1 if i != 6 else 0.0, 0.1, (i, 0, 0), (0, 0, 2.0))
    a = layer.arrays()
    assert len(layer) == 5 and layer.total == 8
    assert a.stamps.tolist() == [3.0, 4.0, 5.0, 6.0, 7.0]
    assert a.positions[:, 0].tolist() == [3.0, 4.0, 5.0, 6.0, 7.0]
    assert np.allclose(a.boresights, [0, 0, 1])
    assert layer.rates() == pytest.approx([30.0, 40.0, 50.0, 0.0, 70.0])
    with pytest.raises(ValueError):
        layer.add(0.0, 1, 0.1, 0.1, (0, 0, 0), (0, 0, 0))


def test_layer_grows_to_its_capacity_keeping_every_reading_then_rings():
    cap = 3 * GammaLayer.FIRST_ROOM + 5  # room doubles twice, then is cut to the capacity
    layer = GammaLayer(capacity=cap)
    assert len(layer._stamps) == GammaLayer.FIRST_ROOM  # nothing reserved up front
    n = cap + 7
    for i in range(n):
        layer.add(float(i), i % 50, 0.1, 0.1, (i, -i, 0), (1.0, 0, 0))
        if i + 1 == cap:
            a = layer.arrays()
            assert len(a) == cap and a.stamps.tolist() == list(range(cap))
            assert a.positions[:, 1].tolist() == [-i for i in range(cap)]
    assert len(layer._stamps) == cap and len(layer) == cap and layer.total == n
    a = layer.arrays()
    assert a.stamps.tolist() == [float(i) for i in range(7, n)]  # oldest first, the first 7 dropped
    assert a.counts.tolist() == [i % 50 for i in range(7, n)]


def test_reading_from_a_gamma_counts_message(desc):
    t = frames.base_in_odom(desc, 1.0, 2.0, 0.7) @ frames.gamma_in_base(desc, 0.3, -0.4, 0.2)
    q = frames.quaternion_xyzw(t[:3, :3])
    pose = m.pose(*t[:3, 3], orientation=m.quaternion(*q))
    msg = m.decode(m.encode(m.gamma_counts(12.5, 17, 0.1, 0.0998, 170.3, pose, 30.0)), m.GAMMA_COUNTS)
    r = m.read_gamma_counts(msg)
    assert (r.stamp, r.counts, r.live_time_s, r.interval_s) == pytest.approx((12.5, 17, 0.0998, 0.1))
    assert r.position == pytest.approx(t[:3, 3])
    assert r.boresight == pytest.approx(t[:3, 0])


def test_reduce_readings_keeps_counts_and_live_time(desc):
    layer = simulate(desc, sweep_poses(desc, ring_stops(4)), SOURCE, 4e8, seed=1)
    a = layer.arrays()
    r = reduce_readings(a, 300)
    assert len(r) <= 300
    b = reduce_readings(a, len(a) // 2)  # pairs only: nothing thinned
    assert b.counts.sum() == a.counts.sum() and b.live_time_s.sum() == pytest.approx(a.live_time_s.sum())
    assert np.allclose(np.linalg.norm(b.boresights, axis=1), 1.0)


# ---------------------------------------------------------------------------------------------
# the profile likelihood


def test_newton_profile_matches_a_brute_force_search_over_activity(desc):
    layer = simulate(desc, sweep_poses(desc, ring_stops(6)), SOURCE, 4e8, seed=2)
    a = layer.arrays()
    est = SourceEstimator(desc)
    cands = np.array([SOURCE, SOURCE + (0.3, 0.0, 0.1), (0.0, 3.0, 1.0), (4.5, -1.5, 0.0)])
    log_l, act = est.profile(a, cands)
    g = est.rates_per_bq(a, cands)
    b = desc.sensors.gamma.background_cps
    for j in range(len(cands)):
        grid = np.linspace(0.0, 3.0 * max(act[j], 1e6), 20001)
        ll = np.log(grid[:, None] * g[j][None, :] + b) @ a.counts - grid * (g[j] @ a.live_time_s)
        assert act[j] == pytest.approx(grid[np.argmax(ll)], rel=1e-3, abs=grid[1])
        assert log_l[j] == pytest.approx(ll.max(), abs=1e-6)
    assert np.argmax(log_l) == 0


# ---------------------------------------------------------------------------------------------
# the estimate


def test_estimates_the_source_position_activity_and_region(desc):
    activity = 4e8
    layer = simulate(desc, sweep_poses(desc, ring_stops()), SOURCE, activity, seed=0)
    assert 1900 <= len(layer) <= 2000
    est = SourceEstimator(desc).estimate(layer, room_map())
    assert est is not None
    assert np.linalg.norm(est.position - SOURCE) < 0.3
    assert 1 / 1.5 < est.activity_bq / activity < 1.5
    assert np.all(est.region_min <= SOURCE) and np.all(est.region_max >= SOURCE)  # the 95 % region holds it
    d = np.linalg.norm(est.region_points - SOURCE, axis=1)
    assert d.min() <= est.spacing_m * math.sqrt(3) / 2 + 1e-9  # a region candidate next to the truth
    assert est.region_count == len(est.region_points) <= 500
    assert np.all(est.std_xyz > 0) and np.all(est.std_xyz < 0.3)
    assert est.covariance.shape == (3, 3) and np.allclose(np.sqrt(np.diag(est.covariance)), est.std_xyz)
    assert est.n_readings == len(layer) and est.significance > 100
    assert abs(est.activity_bq - activity) < 4 * est.activity_std_bq + 0.1 * activity
    assert est.log_likelihood < 0 and math.isfinite(est.log_likelihood)
    # every region point is within the chi2 bound of the best, by the estimator's own profile
    rl, _ = SourceEstimator(desc).profile(layer.arrays(), est.region_points)
    lb, _ = SourceEstimator(desc).profile(layer.arrays(), est.position[None, :])
    assert np.all(2 * (lb[0] - rl) <= CHI2_3DOF_95 + 1e-9)


def test_estimate_without_a_map_uses_the_detector_volume(desc):
    layer = simulate(desc, sweep_poses(desc, ring_stops(8), pans=40), SOURCE, 4e8, seed=5)
    est = SourceEstimator(desc).estimate(layer, None)
    assert est is not None and np.linalg.norm(est.position - SOURCE) < 0.3


def test_background_only_gives_no_source(desc):
    poses = sweep_poses(desc, ring_stops())
    estimator = SourceEstimator(desc)
    for seed in range(3):
        layer = simulate(desc, poses, SOURCE, 0.0, seed=10 + seed)
        est = estimator.estimate(layer, room_map())
        assert est is None or est.activity_bq - 2 * est.activity_std_bq <= 0


def test_too_few_readings_give_no_source(desc):
    layer = simulate(desc, sweep_poses(desc, ring_stops(1), pans=5, tilts_deg=(0.0, 10.0, 20.0)), SOURCE, 4e8)
    assert len(layer) == 15
    assert SourceEstimator(desc).estimate(layer, room_map()) is None


def test_coarse_to_fine_evaluates_a_small_share_of_a_20k_lattice(desc):
    # What keeps the estimate fast (its time is bench/bench_gamma_sources.py's): few candidates.
    poses = sweep_poses(desc, ring_stops(), pans=56)[:2000]
    layer = simulate(desc, poses, SOURCE, 4e8, seed=4)
    vm = room_map((-3.0, -3.0, 0.0), (7.0, 5.0, 2.5))  # 51 x 41 x 8 lattice points at 0.2 m
    estimator = SourceEstimator(desc)
    lo, hi = estimator.volume(layer.arrays(), vm)
    lattice = grid_count(lo, hi, estimator.spacing)
    assert 15_000 < lattice <= estimator.max_candidates
    est = estimator.estimate(layer, vm, max_readings=2000)
    assert est is not None and np.linalg.norm(est.position - SOURCE) < 0.1
    assert est.n_candidates < 0.1 * lattice, est.n_candidates
