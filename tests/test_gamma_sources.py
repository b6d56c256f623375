"""Several attenuated point sources in the default cell: the survey, the fit, the order by BIC.

Readings come from the simulator's own model (robot_agent.sim.gamma.GammaModel.sample: the
response, attenuation along rays through the world's solids, dead time, Poisson counts) at the
detector poses robot_agent.model.frames gives for a stop-and-scan survey inside the cell: at each
stop a full pan sweep at two tilts.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from groundstation.export import write_dose_csv, write_gamma_csv
from groundstation.mapping.attenuation import SiteModel, SiteSolid
from groundstation.mapping.dose import DOSE_POINTS, GAMMA_H10_USV_M2_PER_H_MBQ, dose_rates
from groundstation.mapping.gamma import GammaLayer, GammaReading
from groundstation.mapping.gamma_sources import SourcesEstimator
from groundstation.mapping.mission_map import MissionMap
from groundstation.mapping.voxels import VoxelMap
from groundstation.status_text import estimate_text
from robot_agent.model import frames
from robot_agent.model.detector import recorded_rate
from robot_agent.sim.gamma import GammaModel
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world import World, robot_outline
from robot_agent.sim.world_builder import box

# Stops inside the cell, clear of every solid (checked below), from the port towards the back wall.
CELL_STOPS = ((0.9, 0.0, 0.0), (1.6, 0.0, 0.0), (1.5, -0.6, 0.0), (2.2, -0.5, 0.0), (2.2, 0.3, 0.0),
              (2.0, 1.0, 0.0), (2.6, -0.6, 0.0), (2.9, -0.3, 0.0), (2.9, 0.3, 0.0), (3.6, -0.3, 0.0),
              (3.4, 1.3, 0.0))
LIFT_RAD = math.radians(45.0)


def survey_poses(desc, stops=CELL_STOPS, pans=90, tilts_deg=(0.0, -20.0)):
    """(positions (N, 3), boresights (N, 3)) of the detector: a full pan sweep per tilt at each stop."""
    pos, bore = [], []
    for x, y, th in stops:
        base = frames.base_in_odom(desc, x, y, th)
        for tilt in tilts_deg:
            for k in range(pans):
                pan = -math.pi + 2 * math.pi * (k + 0.5) / pans
                t = base @ frames.gamma_in_base(desc, LIFT_RAD, pan, math.radians(tilt))
                pos.append(t[:3, 3].copy())
                bore.append(t[:3, 0].copy())
    return np.array(pos), np.array(bore)


def survey(desc, world: World, seed: int = 0, **kw) -> GammaLayer:
    """The survey's readings: the simulator's GammaModel rates, sampled as its ``sample`` does (dead
    time, Poisson, the dead-time cap, live time), for all poses at once."""
    model = GammaModel(world, Raycaster(world), desc.sensors.gamma)
    rng = np.random.default_rng(seed)
    dt = 1.0 / desc.sensors.gamma.rate_hz
    tau = model.params.dead_time_s
    pos, bore = survey_poses(desc, **kw)
    counts = rng.poisson(recorded_rate(model.true_rates(pos, bore), tau) * dt)
    counts = np.minimum(counts, int(dt / tau))
    layer = GammaLayer()
    for i in range(len(pos)):
        layer.append(GammaReading(i * dt, int(counts[i]), dt - counts[i] * tau, dt, pos[i], bore[i]))
    return layer


def with_sources(world: World, names: tuple[str, ...]) -> World:
    """The world with only the named sources (same solids and materials)."""
    return World("cell_" + "_".join(names) if names else "cell_empty", world.solids, world.materials,
                 [s for s in world.sources if s.name in names], world.start, world.floor_material,
                 collision_band=world.collision_band)


def cell_map() -> VoxelMap:
    """The map's bounds as a survey from the outer area through the port would leave them."""
    vm = VoxelMap()
    vm.insert(np.array([(-3.5, -2.0, 0.0), (4.5, 2.0, 2.5)]))
    return vm


@pytest.fixture(scope="module")
def site(world) -> SiteModel:
    return SiteModel.from_world(world)


@pytest.fixture(scope="module")
def cell_readings(desc, world) -> GammaLayer:
    return survey(desc, world)


@pytest.fixture(scope="module")
def cell_estimate(desc, site, cell_readings):
    return SourcesEstimator(desc, site).estimate(cell_readings, cell_map())


def truth(world, name):
    return next(s for s in world.sources if s.name == name)


def nearest(est, position):
    return min(est.sources, key=lambda e: float(np.linalg.norm(e.position - position)))


# ---------------------------------------------------------------------------------------------
# the site model's path lengths


def test_the_survey_stops_are_clear_of_every_solid(desc, world):
    assert [w for x, y, th in CELL_STOPS if (w := world.collides(robot_outline(desc, x, y, th, 0.0, 0.0)))] == []


def test_path_length_and_transmission_through_a_slab_are_the_closed_form():
    t, mu = 0.025, 123.0
    slab = box((1.0, -0.5, 0.0), (1.0 + t, 0.5, 1.0))
    sm = SiteModel([SiteSolid("slab", "lead", np.asarray(slab.vertices), np.asarray(slab.faces))], {"lead": mu})
    assert sm.concave_names == ()  # a box is clipped as a convex solid
    p0 = np.array([[0.0, 0.0, 0.5], [0.0, -0.2, 0.3], [0.0, 0.0, 0.5], [1.01, 0.1, 0.5], [0.0, 0.0, 0.5]])
    p1 = np.array([[2.0, 0.0, 0.5], [2.0, 0.3, 0.6], [0.9, 0.0, 0.5], [3.0, 0.1, 0.5], [1.01, 0.0, 0.5]])
    d = p1[1] - p0[1]
    want = [t, t * np.linalg.norm(d) / d[0], 0.0, t - 0.01, 0.01]  # normal, oblique 1/cos, short, from inside, into
    assert sm.path_lengths(p0, p1)[:, 0] == pytest.approx(want, abs=1e-12)
    assert sm.transmission(p0[:1], p1[:1]) == pytest.approx([math.exp(-mu * t)], rel=1e-12)
    assert sm.transmission(p1[:1], p0[:1]) == pytest.approx([math.exp(-mu * t)], rel=1e-12)  # reversed


def test_path_lengths_match_the_simulators_ray_caster_in_the_default_world(world, site):
    rc = Raycaster(world)
    rng = np.random.default_rng(3)
    p0 = rng.uniform((-3.4, -1.9, 0.05), (4.4, 1.9, 1.2), (20_000, 3))
    p1 = rng.uniform((-3.4, -1.9, 0.0), (4.4, 1.9, 1.5), (20_000, 3))
    ours = site.path_lengths(p0, p1)
    theirs = rc.path_lengths_many(p0, p1)[:, [rc.materials.index(m) for m in site.materials]]
    assert site.concave_names == ("port_wall",)  # through open3d; the other 19 solids are clipped
    assert (theirs > 0).any(axis=1).mean() > 0.3  # many segments cross something
    assert np.abs(ours - theirs).max() < 2e-5  # the simulator's scene is float32
    assert pickle.loads(pickle.dumps(site)).path_lengths(p0[:500], p1[:500]) == pytest.approx(ours[:500])


# ---------------------------------------------------------------------------------------------
# the estimate in the default cell


def test_default_cell_finds_both_sources_and_their_activities(world, cell_estimate):
    est = cell_estimate
    assert est is not None and est.attenuation and est.model_order == 2 and len(est.sources) == 2
    for name in ("cs137_plinth", "cs137_shielded"):
        src = truth(world, name)
        e = nearest(est, src.position)
        assert np.linalg.norm(e.position - src.position) < 0.3, name
        assert 1 / 1.5 < e.activity_bq / src.activity_bq < 1.5, name
        assert e.significance > 100 and e.activity_std_bq < 0.1 * e.activity_bq
        # the truth lies in (or within a lattice step of) the source's own 95 % region
        assert np.all(e.region_min - e.spacing_m <= src.position) and np.all(src.position <= e.region_max + e.spacing_m)
    assert est.sources[0].activity_bq >= est.sources[1].activity_bq  # strongest first
    assert {id(nearest(est, truth(world, n).position)) for n in ("cs137_plinth", "cs137_shielded")} == \
        {id(e) for e in est.sources}  # one estimate per true source
    # BIC: two sources beat one and none by far; a third did not raise log L by 25 (not fitted)
    assert len(est.bic) == 3 and est.bic[2] < est.bic[1] - 100 < est.bic[0] - 1000
    assert est.bic[2] == pytest.approx(-2 * est.log_likelihoods[2] + 8 * math.log(est.n_readings))


def test_without_the_site_model_the_shielded_source_reads_weak(desc, world, cell_readings, cell_estimate):
    free = SourcesEstimator(desc).estimate(cell_readings, cell_map())
    assert free is not None and not free.attenuation
    shielded = truth(world, "cs137_shielded")
    assert nearest(free, shielded.position).activity_bq < 0.85 * nearest(cell_estimate, shielded.position).activity_bq
    # the site model explains the same counts far better (same number of parameters)
    assert cell_estimate.log_likelihoods[2] - free.log_likelihoods[2] > 100
    assert "free space" in estimate_text(free) and "free space" not in estimate_text(cell_estimate)


@pytest.mark.parametrize("names, order", [(("cs137_plinth",), 1), ((), 0)])
def test_the_order_follows_the_world(desc, world, site, names, order):
    w = with_sources(world, names)
    est = SourcesEstimator(desc, site).estimate(survey(desc, w, seed=7), cell_map())
    assert est is not None and est.model_order == order and len(est.sources) == order
    assert int(np.argmin(est.bic)) == order
    for src in w.sources:
        e = nearest(est, src.position)
        assert np.linalg.norm(e.position - src.position) < 0.3
        assert 1 / 1.5 < e.activity_bq / src.activity_bq < 1.5
    if order == 0:
        assert "no source above background" in estimate_text(est)


def test_activities_satisfy_the_poisson_optimality_conditions(desc, site, cell_readings, cell_estimate):
    """At the fit, d log L / d A_j = sum n C_j / r - sum t C_j = 0 for every A_j > 0."""
    from groundstation.mapping.gamma import reduce_readings
    from groundstation.mapping.gamma_sources import _Model

    est = SourcesEstimator(desc, site)
    a = reduce_readings(cell_readings.arrays(), 2000)
    m = _Model(est, a, 0.05)
    cols = m.columns(np.array([e.position for e in cell_estimate.sources]), exact=True)
    act = np.array([e.activity_bq for e in cell_estimate.sources])
    rate = est.background_cps + act @ cols
    grad = cols @ (a.counts / rate) - cols @ a.live_time_s
    assert np.abs(grad * act).max() < 1e-3 * a.counts.sum()  # relative to the counts: ~0
    fitted, _ = est._fit_activities(m, cols, act * 0.5)  # from elsewhere: the same optimum
    assert fitted == pytest.approx(act, rel=1e-4)


def test_the_search_evaluates_a_bounded_number_of_candidates(desc, site, cell_readings):
    # Its time is bench/bench_gamma_sources.py's; here what bounds it: candidates, not the lattice.
    est = SourcesEstimator(desc, site).estimate(cell_readings, cell_map())
    assert est is not None and est.n_readings == len(cell_readings) == 1980
    assert est.n_candidates < 20_000, est.n_candidates


# ---------------------------------------------------------------------------------------------
# the dose-rate layer


def test_dose_rate_constant_and_closed_forms(site):
    # 0.851 photons x 3.73 pSv cm^2 / (4 pi) per Bq s at 1 m: 0.0909 uSv m^2 / (h MBq)
    per_mbq_h = 1e6 * 3600 * 1e6  # Bq per MBq, s per h, uSv per Sv
    assert pytest.approx(0.851 * 3.73e-16 / (4 * math.pi) * per_mbq_h, rel=1e-12) == GAMMA_H10_USV_M2_PER_H_MBQ
    assert 0.085 < GAMMA_H10_USV_M2_PER_H_MBQ < 0.095
    src, act = np.array([[0.0, 0.0, 0.5]]), np.array([1e9])
    q = np.array([[2.0, 0.0, 0.5], [0.0, 1.0, 0.5]])
    assert dose_rates(q, src, act) == pytest.approx(GAMMA_H10_USV_M2_PER_H_MBQ * 1000 / np.array([4.0, 1.0]))
    t, mu = 0.025, 123.0
    slab = box((1.0, -0.5, 0.0), (1.0 + t, 0.5, 1.0))
    sm = SiteModel([SiteSolid("slab", "lead", np.asarray(slab.vertices), np.asarray(slab.faces))], {"lead": mu})
    assert dose_rates(q, src, act, sm) == pytest.approx(dose_rates(q, src, act) * [math.exp(-mu * t), 1.0])
    # voxel centres 5 mm inside the slab read the rate just outside its nearest face: shielded on the
    # far face, open on the near one
    faces = np.array([[1.0 + t - 0.005, 0.0, 0.5], [1.005, 0.0, 0.5]])
    r = np.array([1.0 + t, 1.0]) + [1e-4, -1e-4]
    want = GAMMA_H10_USV_M2_PER_H_MBQ * 1000 / r**2 * [math.exp(-mu * t), 1.0]
    assert dose_rates(faces, src, act, sm) == pytest.approx(want, rel=1e-9)


def test_mission_map_estimates_with_the_site_and_draws_a_dose_layer(desc, world, site, cell_readings, tmp_path):
    mm = MissionMap(desc, site=site)
    a = cell_readings.arrays()
    for i in range(len(a)):
        mm.add_gamma(GammaReading(a.stamps[i], int(a.counts[i]), a.live_time_s[i], a.interval_s[i],
                                  a.positions[i], a.boresights[i]))
    floor = np.stack(np.meshgrid(np.arange(0.55, 4.45, 0.02), np.arange(-1.95, 1.95, 0.02), [0.01]), -1).reshape(-1, 3)
    mm.voxels.insert(np.vstack((floor, [(-3.5, -2.0, 0.0), (4.5, 2.0, 2.5)])))
    assert mm.update_estimate(0.0, force=True)
    est = mm.estimate
    assert est.model_order == 2 and est.attenuation
    assert len(est.dose_points) == DOSE_POINTS and np.all(est.dose_usv_h > 0)
    # the layer is the sources' dose: by the closed form, at the floor point nearest the open source
    plinth = truth(world, "cs137_plinth").position
    i = int(np.argmin(np.linalg.norm(est.dose_points - (3.0, -1.3, 0.01), axis=1)))
    pos = np.array([e.position for e in est.sources])
    act = np.array([e.activity_bq for e in est.sources])
    assert est.dose_usv_h[i] == pytest.approx(dose_rates(est.dose_points[i:i + 1], pos, act, site)[0], rel=1e-6)
    assert est.dose_usv_h.max() > 100 * np.median(est.dose_usv_h) > 0  # hot spots under the sources
    assert np.linalg.norm(nearest(est, plinth).position - plinth) < 0.3
    assert "2 sources at" in estimate_text(est)
    restored = pickle.loads(pickle.dumps(mm))  # review pickles maps whole, site model included
    assert restored.estimator.site.path_lengths([[1.0, 1.0, 0.3]], [[2.8, 1.2, 0.15]]) == pytest.approx(
        site.path_lengths([[1.0, 1.0, 0.3]], [[2.8, 1.2, 0.15]]))
    # the export's files: the sources as comment lines, the dose at every point
    write_gamma_csv(tmp_path / "g.csv", mm, est)
    head = [ln for ln in (tmp_path / "g.csv").read_text().splitlines() if ln.startswith("#")]
    assert len(head) == 3 and head[0].startswith("# source 1:") and "attenuated" in head[2]
    n = write_dose_csv(tmp_path / "d.csv", floor[:100], est, site)
    rows = np.loadtxt(tmp_path / "d.csv", delimiter=",", comments="#", skiprows=2)
    assert n == 100 and rows.shape == (100, 4)
    assert rows[:, 3] == pytest.approx(dose_rates(rows[:, :3], pos, act, site), rel=1e-3, abs=1e-4)
