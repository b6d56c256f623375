"""The cloud-against-the-world distance of bench/bench_survey.py (tests/survey.py), on points placed at
known distances from the default cell's surfaces."""

from __future__ import annotations

import numpy as np
import pytest
from survey import cloud_figures, surface_distances

from robot_agent.model.trajectory_metrics import trajectory_error


def test_points_at_known_distances_from_the_walls_and_floor(world):
    # The cell's east wall has its inner face at x = 4.5 (robot_agent/sim/world_builder.py); the
    # floor is at z = 0. Points in the open, far from every other surface:
    pts = np.array([
        [4.45, -0.3, 1.2],   # 5 cm in front of the east wall
        [4.40, 0.1, 1.8],    # 10 cm in front of it
        [4.5, -0.2, 1.5],    # on it
        [2.8, 0.0, 0.05],    # 5 cm above the floor, mid-cell
        [2.8, 0.3, -0.02],   # 2 cm into the floor slab: still 2 cm from its surface
        [-1.0, 0.0, 0.3],    # the outer area, 30 cm above the floor
    ])
    d = surface_distances(pts, world)
    np.testing.assert_allclose(d, [0.05, 0.10, 0.0, 0.05, 0.02, 0.30], atol=1e-4)


def test_figures_of_a_cloud_off_the_wall(world):
    rng = np.random.default_rng(0)
    n = 1000
    off = np.where(np.arange(n) < 990, 0.03, 0.25)  # 1% of the points 25 cm off the wall, the rest 3 cm
    pts = np.column_stack([4.5 - off, rng.uniform(-0.5, 0.5, n), rng.uniform(1.0, 2.0, n)])
    f = cloud_figures(surface_distances(pts, world))
    assert f.points == n
    assert f.p50_m == pytest.approx(0.03, abs=1e-4) and f.p95_m == pytest.approx(0.03, abs=1e-4)
    assert f.beyond_pct == pytest.approx(1.0)


def test_trajectory_error_against_an_interpolated_truth():
    truth = np.array([[0.0, 0.0, 0.0, 0.0], [10.0, 1.0, 0.0, 0.0]])  # 0.1 m/s along x
    est = np.array([[2.0, 0.2, 0.03, 0.0], [5.0, 0.54, 0.0, 0.0], [20.0, 9.0, 9.0, 0.0]])  # the last is past the truth
    e = trajectory_error(est, truth)
    assert e.samples == 2
    assert e.max_m == pytest.approx(0.04) and e.rmse_m == pytest.approx(np.sqrt((0.03**2 + 0.04**2) / 2))
