"""GSI and Borisov's determinant: reference values, the paper's symmetry, and consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.model.controllability import (
    TRIPLETS,
    borisov_dets,
    controllability,
    controllability_map,
    fixed_leg_jacobian,
    grid_angles,
    gsi,
    gsi_by_set,
)

DEG = math.pi / 180
RNG = np.random.default_rng(7)


def test_gsi_reference_value(kp):
    assert gsi_by_set(kp, 0, 0)["1234"] == pytest.approx(0.2357, abs=5e-5)  # SPEC section 4


def test_gsi_by_definition():
    # orthonormal columns: C = I, ||C|| = ||C^-1|| = 1
    q, _ = np.linalg.qr(RNG.normal(size=(4, 3)))
    assert gsi(q) == pytest.approx(1.0)
    # scale-free, and for a diagonal C = diag(c) it is 3 / sqrt(sum c^2 * sum 1/c^2)
    w = np.diag([1.0, 2.0, 3.0])
    c = np.array([1.0, 4.0, 9.0])
    assert gsi(w) == pytest.approx(3 / math.sqrt((c**2).sum() * (1 / c**2).sum()))
    assert gsi(5 * w) == pytest.approx(gsi(w))
    assert gsi(np.array([[1.0, 0, 0], [2.0, 0, 0], [0, 1.0, 0]])) == 0.0  # rank deficient


def test_det_vanishes_at_45_45(kp):
    # SPEC / paper: (45, -45) "known to cause loss of controllability"
    c = controllability(kp, 45 * DEG, -45 * DEG)
    assert c.det_min == pytest.approx(0.0, abs=1e-12)
    assert c.gsi_min == 0.0
    assert c.det_max > 0.5
    assert controllability(kp, 0, 0).det_min > 0.4


def test_borisov_agrees_with_the_wheel_jacobian(kp):
    """|d_c| is |det| of the triplet's rows of W with the 1 / (r_w cos alpha) factors removed."""
    for _ in range(30):
        a, b = RNG.uniform(-0.1, 3.2), RNG.uniform(-3.2, 0.1)
        w = fixed_leg_jacobian(kp, a, b)
        scale = np.array([kp.wheel_radius * math.cos(al) for al in kp.alpha])
        dets = borisov_dets(kp, a, b)
        for s in TRIPLETS:
            expect = abs(np.linalg.det(w[list(s)] * scale[list(s), None]))
            assert dets["".join(str(i + 1) for i in s)] == pytest.approx(expect, abs=1e-12)


# Mirroring front and back maps wheel i to wheel 5 - i, so a set maps to its mirror set.
MIRROR = {"123": "234", "124": "134", "134": "124", "234": "123", "1234": "1234"}


def test_paper_symmetry(kp):
    """n_c(phi_a, phi_b) = n_c(-phi_b, -phi_a), set by mirrored set; min and max therefore too."""
    for _ in range(100):
        a = RNG.uniform(-0.1, 3.2)
        b = RNG.uniform(-3.2, 0.1)
        c, m = controllability(kp, a, b), controllability(kp, -b, -a)
        for k, v in c.gsi.items():
            assert m.gsi[MIRROR[k]] == pytest.approx(v, abs=1e-9)
        for k, v in c.det.items():
            assert m.det[MIRROR[k]] == pytest.approx(v, abs=1e-9)
        assert m.gsi_min == pytest.approx(c.gsi_min, abs=1e-9)
        assert m.det_max == pytest.approx(c.det_max, abs=1e-9)


def test_inverted_u_loses_controllability(kp):
    """Paper: both metrics approach zero as |phi| -> 180 deg (the inverted U)."""
    u = controllability(kp, 0, 0)
    inv = controllability(kp, 180 * DEG, -180 * DEG)
    assert inv.gsi["1234"] < 0.1 * u.gsi["1234"]
    assert inv.det_max < 0.25 * u.det_max
    along = [controllability(kp, a * DEG, -a * DEG).gsi["1234"] for a in (90, 120, 150, 170, 180)]
    assert all(g1 > g2 for g1, g2 in zip(along, along[1:]))


def test_grid_and_map(kp, desc):
    g1 = grid_angles(desc.limits.leg_1.lo, desc.limits.leg_1.hi, 5)
    assert np.degrees(g1[0]) == pytest.approx(-5) and np.degrees(g1[-1]) == pytest.approx(180)
    assert len(g1) == 38
    phi1, phi2 = g1[::9], grid_angles(desc.limits.leg_2.lo, desc.limits.leg_2.hi, 5)[::9]
    cmap = controllability_map(kp, phi1, phi2)
    for i, a in enumerate(phi1):
        for j, b in enumerate(phi2):
            c = controllability(kp, a, b)
            assert cmap.gsi_min[i, j] == pytest.approx(c.gsi_min)
            assert cmap.det_max[i, j] == pytest.approx(c.det_max)
