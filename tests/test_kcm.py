"""The KCM rank check (paper Eq 22): rank 10 with four wheels everywhere, the drop of each three-wheel
subset exactly on its Borisov determinant's zeros, and the closed form behind it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.model.controllability import TRIPLETS, borisov_dets, grid_angles, set_label
from robot_agent.model.dynamics import DynamicParams, ViscousFriction, forward_dynamics
from robot_agent.model.kcm import (
    STATE_DIM,
    controllability_matrix,
    degrees,
    equilibrate,
    kcm,
    kcm_by_set,
    kcm_map,
    linearise,
)
from robot_agent.model.kinematics import actuation_matrix, wheel_jacobian

DEG = math.pi / 180
DET_ZERO = 1e-9  # |det| below this is a zero: exact zeros come out near 1e-17, the nearest miss is 1.4e-6


@pytest.fixture(scope="module")
def params(desc) -> DynamicParams:
    return DynamicParams.from_description(desc)


@pytest.fixture(scope="module")
def grid(desc, params):
    """The 5 deg grid over the joint ranges, its KCM map (default friction, then none) and dets."""
    phi1 = grid_angles(desc.limits.leg_1.lo, desc.limits.leg_1.hi, 5)
    phi2 = grid_angles(desc.limits.leg_2.lo, desc.limits.leg_2.hi, 5)
    dets = {set_label(s): np.array([[borisov_dets(params.kin, a, b)[set_label(s)] for b in phi2] for a in phi1])
            for s in TRIPLETS}
    return phi1, phi2, kcm_map(params, phi1, phi2), kcm_map(params, phi1, phi2, ViscousFriction.off()), dets


def test_rank_10_at_every_grid_point_with_four_wheels(grid):
    """The paper's result: rank(ctrb[A_L, B_L]) = 10 at every 5 deg configuration."""
    phi1, phi2, kmap, kmap_off, _ = grid
    assert kmap.rank["1234"].shape == (38, 38)
    assert np.all(kmap.rank["1234"] == STATE_DIM)
    assert np.all(kmap_off.rank["1234"] == STATE_DIM)
    assert kmap.sigma_min["1234"].min() > 1e-4  # far from the ~1e-10 tolerance everywhere


@pytest.mark.parametrize("label", [set_label(s) for s in TRIPLETS])
def test_triplet_rank_drops_exactly_where_its_borisov_det_vanishes(grid, label):
    """rank < 10 iff |det| = 0 (to 1e-9) on the grid; there rank(B_x) = 4, and the rank is 9 with
    friction (5 + rank B_x: one conserved momentum) and 8 without (2 rank B_x)."""
    _, _, kmap, kmap_off, dets = grid
    zero = dets[label] < DET_ZERO
    assert zero.sum() == 1  # the 5 deg grid meets each triplet's zero curves at one point
    np.testing.assert_array_equal(kmap.rank[label] < STATE_DIM, zero)
    np.testing.assert_array_equal(kmap_off.rank[label] < STATE_DIM, zero)
    assert np.all(kmap.rank[label][zero] == 9) and np.all(kmap_off.rank[label][zero] == 8)
    assert np.all(kmap.rank_bx[label][zero] == 4) and np.all(kmap.rank_bx[label][~zero] == 5)
    # the tolerance separates the two cleanly: exact zeros near 1e-16, the rest above 1e-8
    assert kmap.sigma_min[label][zero].max() < 1e-14
    assert kmap.sigma_min[label][~zero].min() > 1e-8


def test_where_the_triplets_drop(grid):
    """(45, -45): wheels 2 and 3 both have their roller axis along x at the same y (the lines of
    two constraints coincide), so (1,2,3) and (2,3,4) lose rank; (135, -135) is its mirror for 1, 4."""
    _, _, kmap, _, _ = grid
    assert degrees(kmap.drops("123")) == degrees(kmap.drops("234")) == [(45.0, -45.0)]
    assert degrees(kmap.drops("124")) == degrees(kmap.drops("134")) == [(135.0, -135.0)]


def test_known_zero_at_45_45(params):
    by_set = kcm_by_set(params, 45 * DEG, -45 * DEG)
    assert by_set["1234"].rank == 10
    assert by_set["123"].rank < 10 and by_set["234"].rank < 10
    assert by_set["124"].rank == 10 and by_set["134"].rank == 10
    assert all(r.state_dim == 10 for r in by_set.values())


def test_bx_is_a_transpose_and_its_rank_is_two_plus_rank_w(params):
    """B_x = N^T B = A^T (D_w^T for the wheel torques, I for the legs), so for a triplet S
    rank(B_x) = 2 + rank(W_S), W_S = D_w[S, :3], and |det W_S| = prod 1 / (r_w |cos alpha|) |d_c|."""
    rng = np.random.default_rng(22)
    kp = params.kin
    for _ in range(20):
        x = np.array([0.0, 0.0, rng.uniform(-3, 3), rng.uniform(-0.1, 3.2), rng.uniform(-3.2, 0.1)])
        lin = linearise(params, x)
        np.testing.assert_allclose(lin.b_x, actuation_matrix(kp, x).T, atol=1e-12)
        dets = borisov_dets(kp, x[3], x[4])
        for s in TRIPLETS:
            w = wheel_jacobian(kp, x)[list(s), :3]
            scale = np.prod([1 / (kp.wheel_radius * abs(math.cos(kp.alpha[i]))) for i in s])
            assert abs(np.linalg.det(w)) == pytest.approx(scale * dets[set_label(s)], rel=1e-9, abs=1e-9)
            lin_s = linearise(params, x, contact=s)
            assert not lin_s.b_x[:, [i for i in range(4) if i not in s]].any()  # the lifted wheel's column


@pytest.mark.parametrize("legs", [(0, 0), (45, -45), (135, -135), (30, -120), (90, -90), (180, -180)])
def test_rank_of_b_l_equals_rank_of_restricted_bx(params, legs):
    for s in [*TRIPLETS, (0, 1, 2, 3)]:
        x = np.array([0, 0, 0, legs[0] * DEG, legs[1] * DEG])
        lin = linearise(params, x, contact=s)
        r = kcm(params, x[3], x[4], s)
        assert np.linalg.matrix_rank(lin.b, tol=1e-9 * np.abs(lin.b).max()) == r.rank_bx
        assert np.linalg.matrix_rank(lin.b_x, tol=1e-9 * np.abs(lin.b_x).max()) == r.rank_bx
        assert (r.rank == STATE_DIM) == (r.rank_bx == 5)


def test_the_uncontrollable_direction_is_the_twist_that_turns_no_wheel(params):
    """At (45, -45) with wheels 1, 2, 3: xi with W_S xi = 0 is a base twist none of them resists;
    v = (xi, 0, 0) has v^T B_x = 0, and w = (-Q_x v, M_x v) is a left null vector of the whole ctrb
    (Popov-Belevitch-Hautus at 0), independent of any rank tolerance."""
    s = (0, 1, 2)
    x = np.array([0, 0, 0, 45 * DEG, -45 * DEG])
    w_s = wheel_jacobian(params.kin, x)[list(s), :3]
    xi = np.linalg.svd(w_s)[2][-1]
    assert np.abs(w_s @ xi).max() < 1e-12
    lin = linearise(params, x, contact=s)
    v = np.concatenate([xi, [0.0, 0.0]])
    assert np.abs(v @ lin.b_x).max() < 1e-12
    left = np.concatenate([-lin.q_x @ v, lin.m_x @ v])
    k = controllability_matrix(lin.a, lin.b)
    assert np.abs(left @ k).max() < 1e-12 * np.abs(k).max()
    assert np.abs(left @ lin.a).max() < 1e-12 and np.linalg.norm(left) > 0.1


def test_linearisation_matches_finite_differences_of_the_forward_dynamics(params):
    """A_L = [[0, I], [0, dD/dx']], B_L = [[0], [dD/du]] at rest; dD/dx = 0 there."""
    fr = ViscousFriction()
    x = np.array([0.1, -0.2, 0.3, 0.7, -1.9])
    lin = linearise(params, x, fr)
    h = 1e-6
    zero5, zero6 = np.zeros(5), np.zeros(6)
    for k in range(5):
        e = np.zeros(5)
        e[k] = h
        d_dxdot = (forward_dynamics(params, x, e, zero6, fr) - forward_dynamics(params, x, -e, zero6, fr)) / (2 * h)
        np.testing.assert_allclose(lin.a[5:, 5 + k], d_dxdot, atol=1e-7)
        d_dx = (forward_dynamics(params, x + e, zero5, zero6, fr) - forward_dynamics(params, x - e, zero5, zero6, fr))
        assert np.abs(d_dx).max() == 0.0
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        d_du = (forward_dynamics(params, x, zero5, e, fr) - forward_dynamics(params, x, zero5, -e, fr)) / (2 * h)
        np.testing.assert_allclose(lin.b[5:, k], d_du, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(lin.a[:5], np.hstack([np.zeros((5, 5)), np.eye(5)]))
    assert not lin.b[:5].any()


def test_rank_does_not_depend_on_heading_or_friction_size(params):
    for fr in (ViscousFriction.off(), ViscousFriction(), ViscousFriction(1.0, 10.0, 1e-3)):
        for theta in (0.0, 1.1, -2.5):
            assert kcm(params, 45 * DEG, -45 * DEG, (0, 1, 2, 3), fr, theta).rank == 10
            assert kcm(params, 45 * DEG, -45 * DEG, (0, 1, 2), fr, theta).rank < 10
            assert kcm(params, 20 * DEG, -70 * DEG, (0, 1, 2), fr, theta).rank == 10


def test_equilibration_is_exact_and_keeps_the_rank():
    """Scaling by powers of two changes no bit of the mantissas: K_eq = D_r K D_c exactly."""
    rng = np.random.default_rng(3)
    low_rank = rng.normal(size=(10, 7)) @ rng.normal(size=(7, 60))  # rank 7
    k = low_rank * np.logspace(-6, 6, 60)[None, :] * np.logspace(-3, 3, 10)[:, None]
    k[:, 7] = 0.0
    eq = equilibrate(k)
    nz = k != 0
    ratio = eq[nz] / k[nz]
    assert np.all(np.log2(ratio) == np.round(np.log2(ratio)))
    assert not eq[:, 7].any()
    # the ratio is a row factor times a column factor (a diagonal scaling on each side)
    r = eq[:, 0] / k[:, 0]
    c = eq[0, nz[0]] / k[0, nz[0]]
    np.testing.assert_array_equal(ratio.reshape(10, -1), np.outer(r, c) / (eq[0, 0] / k[0, 0]))
    rows = np.abs(eq).max(axis=1)
    cols = np.abs(eq[:, nz[0]]).max(axis=0)
    assert rows.max() / rows.min() < 8 and cols.max() / cols.min() < 64  # from 1e6 and 1e12 spreads
    assert np.linalg.matrix_rank(eq) == 7


def test_result_fields(params):
    r = kcm(params, 0.0, 0.0)
    assert r.label == "1234" and r.full_rank
    assert len(r.singular_values) == STATE_DIM and r.singular_values[0] == 1.0
    assert 1e-12 < r.tolerance < 1e-9
    assert r.sigma_min == r.singular_values[9] > r.tolerance
