"""The CZT detector model and the path lengths behind its attenuation, against hand numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.model.detector import (
    CS137_GAMMA_YIELD,
    DetectorParams,
    angular_response,
    recorded_rate,
    response,
)
from robot_agent.sim.gamma import GammaModel
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world import Solid, Source, StartPose, World, load_world, robot_collision_band
from robot_agent.sim.world_builder import box

MU = {"concrete": 17.8, "lead": 123.0, "steel": 57.0}
SOURCE = np.array([0.0, 0.0, 1.0])


def make_world(desc, solids=(), activity: float | None = 1.0e8, position=SOURCE) -> World:
    sources = [Source("s", np.asarray(position, dtype=float), activity)] if activity else []
    return World(
        "t",
        list(solids),
        MU,
        sources,
        StartPose(-3.0, 0.0, 0.0, (0.0, 0.0)),
        "concrete",
        collision_band=robot_collision_band(desc),
    )


def model(desc, world: World) -> GammaModel:
    return GammaModel(world, Raycaster(world), desc.sensors.gamma)


def on_axis_rate(desc, activity: float, r: float) -> float:
    """Hand formula, from the description's numbers: A y / (4 pi r^2) * 1 cm^2 * efficiency."""
    g = desc.sensors.gamma
    side_m = g.crystal_cm3 ** (1 / 3) / 100
    return activity * 0.851 / (4 * math.pi * r**2) * side_m**2 * g.efficiency


# --------------------------------------------------------------------------- path lengths


def lead_block_world(desc, thickness: float = 0.1) -> World:
    return make_world(desc, [Solid("block", "lead", box((1.0, -0.5, 0.0), (1.0 + thickness, 0.5, 1.0)))], activity=None)


def test_path_length_through_a_block_is_exact(desc):
    rc = Raycaster(lead_block_world(desc))
    # through the middle of the faces, where their two triangles share an edge
    assert rc.path_lengths([0.0, 0.0, 0.5], [2.0, 0.0, 0.5]) == pytest.approx({"lead": 0.1}, abs=1e-6)
    # oblique: 0.1 / cos
    p0, p1 = np.array([0.0, -0.2, 0.3]), np.array([2.0, 0.3, 0.6])
    d = p1 - p0
    assert rc.path_lengths(p0, p1)["lead"] == pytest.approx(0.1 * np.linalg.norm(d) / d[0], abs=1e-6)
    # stopping inside, starting inside, stopping short, and reversed
    assert rc.path_lengths([0.0, 0.0, 0.5], [1.04, 0.0, 0.5])["lead"] == pytest.approx(0.04, abs=1e-6)
    assert rc.path_lengths([1.03, 0.0, 0.5], [3.0, 0.0, 0.5])["lead"] == pytest.approx(0.07, abs=1e-6)
    assert rc.path_lengths([1.02, 0.1, 0.5], [1.08, 0.1, 0.5])["lead"] == pytest.approx(0.06, abs=1e-6)
    assert rc.path_lengths([0.0, 0.0, 0.5], [0.9, 0.0, 0.5]) == {}
    assert rc.path_lengths([2.0, 0.0, 0.5], [0.0, 0.0, 0.5]) == pytest.approx({"lead": 0.1}, abs=1e-6)
    # many at once, and a zero-length segment
    many = rc.path_lengths_many(
        np.array([[0.0, 0.0, 0.5], [0.5, 0.5, 0.5]]), np.array([[2.0, 0.0, 0.5], [0.5, 0.5, 0.5]])
    )
    assert many[:, rc.materials.index("lead")] == pytest.approx([0.1, 0.0], abs=1e-6)


def test_path_lengths_add_up_per_material(desc):
    solids = [
        Solid("lead_1", "lead", box((1.0, -0.5, 0.0), (1.05, 0.5, 1.0))),
        Solid("steel_1", "steel", box((2.0, -0.5, 0.0), (2.2, 0.5, 1.0))),
        Solid("lead_2", "lead", box((3.0, -0.5, 0.0), (3.03, 0.5, 1.0))),
    ]
    rc = Raycaster(make_world(desc, solids, activity=None))
    got = rc.path_lengths([0.0, 0.1, 0.4], [4.0, 0.1, 0.4])
    assert got == pytest.approx({"lead": 0.08, "steel": 0.2}, abs=1e-6)
    assert rc.transmission(np.array([[0.0, 0.1, 0.4]]), np.array([[4.0, 0.1, 0.4]]))[0] == pytest.approx(
        math.exp(-123.0 * 0.08 - 57.0 * 0.2), rel=1e-5
    )


def test_default_world_lines_of_sight_from_the_port(desc):
    world = load_world(desc=desc)
    rc = Raycaster(world)
    port = np.array([0.5, 0.0, 0.075])  # the port's mouth on the cell side
    src = {s.name: s for s in world.sources}
    assert rc.path_lengths(port, src["cs137_plinth"].position) == {}
    d = src["cs137_shielded"].position - port
    assert rc.path_lengths(port, src["cs137_shielded"].position) == pytest.approx(
        {"lead": 0.025 * np.linalg.norm(d) / d[0]}, rel=1e-4
    )
    # from the outer area, through 0.5 m of concrete beside the port
    assert rc.path_lengths([-1.0, 0.5, 0.3], [1.0, 0.5, 0.3]) == pytest.approx({"concrete": 0.5}, abs=1e-6)


# --------------------------------------------------------------------------- the response


def test_free_space_rate_matches_the_hand_formula(desc):
    gm = model(desc, make_world(desc))
    p = SOURCE - [1.0, 0.0, 0.0]
    expected = on_axis_rate(desc, 1.0e8, 1.0) + desc.sensors.gamma.background_cps
    assert gm.true_rate(p, [1.0, 0.0, 0.0]) == pytest.approx(expected, rel=1e-9)
    assert gm.expected_rate(p, [2.0, 0.0, 0.0]) == pytest.approx(
        expected / (1 + expected * desc.sensors.gamma.dead_time_s), rel=1e-9
    )
    assert CS137_GAMMA_YIELD == 0.851


def test_pure_response_agrees_with_the_model(desc):
    gm = model(desc, make_world(desc))
    params = DetectorParams.from_spec(desc.sensors.gamma)
    rng = np.random.default_rng(0)
    pos = rng.uniform([-2, -2, 0.2], [2, 2, 2], (20, 3))
    bore = rng.normal(size=(20, 3))
    bg = desc.sensors.gamma.background_cps
    pure = response(pos, bore, SOURCE, 1.0e8, None, params=params) + bg
    assert gm.true_rates(pos, bore) == pytest.approx(pure, rel=1e-9)
    half = response(pos, bore, SOURCE, 1.0e8, np.full(20, 0.5), params=params)
    assert half == pytest.approx((pure - bg) / 2, rel=1e-12)


def test_angular_response_halves_at_half_the_fwhm(desc):
    g = desc.sensors.gamma
    fwhm, floor = math.radians(g.collimator_fwhm_deg), g.off_axis_floor
    assert angular_response(0.0, fwhm, floor) == pytest.approx(1.0)
    assert (angular_response(fwhm / 2, fwhm, floor) - floor) / (1 - floor) == pytest.approx(0.5)
    assert angular_response(math.pi, fwhm, floor) == pytest.approx(floor, abs=1e-12)
    # in a world: detector 1 m from the source, turned off axis by fwhm / 2 and by fwhm
    gm = model(desc, make_world(desc))
    p = SOURCE - [1.0, 0.0, 0.0]
    on = gm.true_rate(p, [1.0, 0.0, 0.0]) - g.background_cps
    for psi, shape in ((fwhm / 2, 0.5), (fwhm, 1 / 16)):
        b = [math.cos(psi), math.sin(psi), 0.0]
        off = gm.true_rate(p, b) - g.background_cps
        assert off / on == pytest.approx(floor + (1 - floor) * shape, rel=1e-9)
    # looking away: only the collimator's leakage
    assert (gm.true_rate(p, [-1.0, 0.0, 0.0]) - g.background_cps) / on == pytest.approx(floor, rel=1e-9)


def test_attenuation_through_a_known_block(desc):
    thick = 0.02
    shield = Solid("shield", "lead", box((-0.5, -0.5, 0.0), (-0.5 + thick, 0.5, 2.0)))
    p, b = SOURCE - [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]
    bg = desc.sensors.gamma.background_cps
    open_rate = model(desc, make_world(desc)).true_rate(p, b) - bg
    shielded = model(desc, make_world(desc, [shield])).true_rate(p, b) - bg
    assert shielded / open_rate == pytest.approx(math.exp(-123.0 * thick), rel=1e-5)
    # obliquely, the path is thick / cos
    p2 = SOURCE - [1.0, 0.6, 0.0]
    b2 = (SOURCE - p2) / np.linalg.norm(SOURCE - p2)
    ratio = (model(desc, make_world(desc, [shield])).true_rate(p2, b2) - bg) / (
        model(desc, make_world(desc)).true_rate(p2, b2) - bg
    )
    assert ratio == pytest.approx(math.exp(-123.0 * thick * math.hypot(1.0, 0.6) / 1.0), rel=1e-5)


def test_dead_time_saturates_at_one_over_tau(desc):
    tau = desc.sensors.gamma.dead_time_s
    assert recorded_rate(1e3, tau) == pytest.approx(1e3 / (1 + 1e3 * tau))
    assert recorded_rate(1e12, tau) == pytest.approx(1 / tau, rel=1e-5)
    gm = model(desc, make_world(desc, activity=1e15))
    p, b = SOURCE - [0.1, 0.0, 0.0], [1.0, 0.0, 0.0]
    n = gm.true_rate(p, b)
    assert n * tau > 1e3
    assert gm.expected_rate(p, b) == pytest.approx(1 / tau, rel=1e-3)
    assert gm.expected_rate(p, b) < 1 / tau
    # even saturated, no interval records more than dt / tau counts and the live time stays >= 0
    rng = np.random.default_rng(5)
    for _ in range(50):
        counts, live = gm.sample(p, b, 0.1, rng)
        assert counts <= 0.1 / tau and live >= 0.0
    # at n tau = 0.5 the live time corrects for it: counts / live time estimates the true rate
    activity = 0.5 / tau / on_axis_rate(desc, 1.0, 1.0)
    gm = model(desc, make_world(desc, activity=activity))
    p = SOURCE - [1.0, 0.0, 0.0]
    n = gm.true_rate(p, b)
    assert n * tau == pytest.approx(0.5, rel=1e-3)
    counts, live = gm.sample(p, b, 1.0, rng)
    assert live == pytest.approx(1.0 - counts * tau)
    sd = math.sqrt(counts) / live**2  # d(c / (1 - c tau)) / dc = 1 / live^2
    assert abs(counts / live - n) < 4 * sd
    assert abs(counts - n) > 4 * sd  # without the correction it would be far off


def test_inverse_square_statistically(desc):
    """Counts at r and 2r, background subtracted, have a ratio of means of 4 (and not 2, nor 8)."""
    rng = np.random.default_rng(12345)
    dt, intervals, r = 0.1, 5000, 0.5
    b = np.array([1.0, 0.0, 0.0])
    world = make_world(desc)
    gm, gm_bg = model(desc, world), model(desc, make_world(desc, activity=None))

    def measure(m: GammaModel, p: np.ndarray) -> tuple[float, float]:
        """Dead-time-corrected rate (counts / live time) and its Poisson standard error."""
        samples = [m.sample(p, b, dt, rng) for _ in range(intervals)]
        counts = sum(c for c, _ in samples)
        live = sum(t for _, t in samples)
        return counts / live, math.sqrt(counts) / live

    near, s_near = measure(gm, SOURCE - r * b)
    far, s_far = measure(gm, SOURCE - 2 * r * b)
    bg, s_bg = measure(gm_bg, SOURCE - r * b)
    net_near, net_far = near - bg, far - bg
    ratio = net_near / net_far
    sigma = ratio * math.sqrt((s_near**2 + s_bg**2) / net_near**2 + (s_far**2 + s_bg**2) / net_far**2)
    assert abs(ratio - 4.0) < 4 * sigma, (ratio, sigma)
    # the test has the power to reject other fall-offs: 1/r (ratio 2) and 1/r^3 (ratio 8)
    assert abs(ratio - 2.0) > 4 * sigma and abs(ratio - 8.0) > 4 * sigma
    # and the near rate is the hand formula's, within Poisson error
    assert abs(net_near - on_axis_rate(desc, 1.0e8, r)) < 4 * math.hypot(s_near, s_bg)


def test_counts_are_poisson(desc):
    rng = np.random.default_rng(7)
    gm = model(desc, make_world(desc))
    p, b = SOURCE - [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]
    dt, n = 0.1, 4000
    x = np.array([gm.sample(p, b, dt, rng)[0] for _ in range(n)], dtype=float)
    mean = gm.expected_rate(p, b) * dt
    assert abs(x.mean() - mean) < 4 * math.sqrt(mean / n)
    # index of dispersion: sum (x - mean)^2 / mean ~ chi2(n - 1), 4 sigma
    d = np.sum((x - x.mean()) ** 2) / x.mean()
    assert abs(d - (n - 1)) < 4 * math.sqrt(2 * (n - 1))


def test_default_world_shielded_source_is_attenuated(desc):
    world = load_world(desc=desc)
    gm = model(desc, world)
    port = np.array([0.5, 0.0, 0.075])
    src = {s.name: s for s in world.sources}["cs137_shielded"]
    b = (src.position - port) / np.linalg.norm(src.position - port)
    other = {s.name: s for s in world.sources}["cs137_plinth"]
    params = DetectorParams.from_spec(desc.sensors.gamma)
    unshielded = response(port, b, src.position, src.activity_bq, params=params)[0]
    leak = response(port, b, other.position, other.activity_bq, params=params)[0]  # off axis, in the open
    d = src.position - port
    trans = math.exp(-123.0 * 0.025 * np.linalg.norm(d) / d[0])
    expected = desc.sensors.gamma.background_cps + unshielded * trans + leak
    assert gm.true_rate(port, b) == pytest.approx(expected, rel=1e-4)
    assert 0.01 < trans < 0.1  # attenuated, yet still seen
