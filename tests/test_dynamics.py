"""The Euler-Lagrange dynamics (paper Eq 13-15) against closed forms and physical checks.

Closed forms are derived here by hand from the description's numbers (uniform solids, point
masses, the wheel-contact kinematics), not read back from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.model.dynamics import (
    ALL_WHEELS,
    N_Q,
    DynamicParams,
    DynamicsError,
    ViscousFriction,
    check_contact,
    constrained_accelerations,
    constraint_matrix,
    coriolis_matrix,
    forward_dynamics,
    kinetic_energy,
    mass_matrix,
    mass_matrix_derivatives,
    null_space,
    null_space_rate,
    reduced_dynamics,
    rk4_step,
    simulate,
)
from robot_agent.model.kinematics import actuation_matrix, forward_map, roller_jacobian, wheel_jacobian

RNG = np.random.default_rng(15)
OFF = ViscousFriction.off()


@pytest.fixture(scope="module")
def params(desc) -> DynamicParams:
    return DynamicParams.from_description(desc)


def random_x() -> np.ndarray:
    return np.array([RNG.uniform(-1, 1), RNG.uniform(-1, 1), RNG.uniform(-math.pi, math.pi),
                     RNG.uniform(-0.1, 3.2), RNG.uniform(-3.2, 0.1)])


def q_of(x: np.ndarray) -> np.ndarray:
    q = np.zeros(N_Q)
    q[:5] = x
    return q


def rot(theta: float) -> np.ndarray:
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


def spec_point_masses(desc, phi1: float, phi2: float) -> list[tuple[float, np.ndarray]]:
    """(mass, F_b plan position) as SPEC section 1 places them, written out here by hand: body + arm
    at the origin, joints at (-+l1, 0), legs at l3 / 2 along u(phi) = (-sin phi, cos phi), wheels 1, 2
    at l3, l2 along leg 1 and wheels 3, 4 at l2, l3 along leg 2."""
    g, m = desc.geometry, desc.masses
    out = [(m.body_arm, np.zeros(2))]
    for leg, (phi, jx) in enumerate(((phi1, -g.l1), (phi2, g.l1))):
        u = np.array([-math.sin(phi), math.cos(phi)])
        j = np.array([jx, 0.0])
        out += [(m.joint, j), (m.legs[leg], j + g.l3 / 2 * u)]
        out += [(m.wheel, j + d * u) for d in ((g.l3, g.l2) if leg == 0 else (g.l2, g.l3))]
    return out


def centre_of_mass(pms: list[tuple[float, np.ndarray]]) -> np.ndarray:
    return sum(mass * xy for mass, xy in pms) / sum(mass for mass, _ in pms)


# -- inertias and M -------------------------------------------------------------------------------


def test_inertias_are_the_uniform_solids_of_the_geometry(desc, params):
    g, m = desc.geometry, desc.masses
    li = params.inertias
    # wheel: 1.15 kg solid cylinder r = 0.0615 m, w = 0.072 m
    assert li.wheel_spin == pytest.approx(0.5 * 1.15 * 0.0615**2)  # 2.175e-3 kg m^2
    assert li.wheel_transverse == pytest.approx(1.15 * (3 * 0.0615**2 + 0.072**2) / 12)
    # body + arm: 3.1 kg box 2 l1 = 0.432 m by 0.10 m
    assert li.body_zz == pytest.approx(3.1 * (0.432**2 + 0.10**2) / 12)
    assert li.leg_zz == pytest.approx((0.7 * (0.4005**2 + 0.01) / 12, 0.8 * (0.4005**2 + 0.01) / 12))
    assert li.roller_spin == pytest.approx(0.5 * li.roller_mass * g.roller_radius**2)
    assert params.total_mass == pytest.approx(m.total) == pytest.approx(9.8)


def test_mass_matrix_symmetric_positive_definite(params):
    for _ in range(40):
        m = mass_matrix(params, np.concatenate([random_x(), RNG.normal(size=8)]))
        np.testing.assert_allclose(m, m.T, atol=1e-14)
        assert np.linalg.eigvalsh(m).min() > 0.5 * params.inertias.roller_spin


def test_mass_matrix_rigid_body_blocks(desc, params):
    """Translation: total mass. Translation-rotation: the first moment m_tot R J c_com. Rotation:
    the sum of I_zz + m |r|^2 about F_b (parallel axes), with the SPEC placement written by hand."""
    for _ in range(20):
        x = random_x()
        m = mass_matrix(params, q_of(x))
        np.testing.assert_allclose(m[:2, :2], 9.8 * np.eye(2), atol=1e-12)
        pms = spec_point_masses(desc, x[3], x[4])
        com = centre_of_mass(pms)
        quarter = np.array([[0.0, -1.0], [1.0, 0.0]])
        np.testing.assert_allclose(m[:2, 2], 9.8 * rot(x[2]) @ quarter @ com, atol=1e-12)
        li = params.inertias
        izz = li.body_zz + sum(li.leg_zz) + 4 * li.wheel_transverse + sum(mass * xy @ xy for mass, xy in pms)
        assert m[2, 2] == pytest.approx(izz, rel=1e-12)
        # sigma and psi: the spins alone, coupled to nothing
        np.testing.assert_allclose(m[5:9, 5:9], li.wheel_spin * np.eye(4))
        np.testing.assert_allclose(m[9:, 9:], li.roller_spin * np.eye(4))
        assert not m[5:, :5].any()


def test_leg_block_is_the_leg_inertia_about_its_joint(desc, params):
    """M[phi_1, phi_1]: leg 1 (box about its joint: I_zz + m (l3/2)^2) and wheels 1, 2 (I_t + m l^2)."""
    g, mm, li = desc.geometry, desc.masses, params.inertias
    expect = li.leg_zz[0] + mm.legs[0] * (g.l3 / 2) ** 2 + 2 * li.wheel_transverse + mm.wheel * (g.l3**2 + g.l2**2)
    for _ in range(5):
        assert mass_matrix(params, q_of(random_x()))[3, 3] == pytest.approx(expect, rel=1e-12)


def test_mass_derivatives_match_finite_differences(params):
    """The code differentiates M analytically; here by central differences (h = 1e-6)."""
    h = 1e-6
    for _ in range(10):
        q = q_of(random_x())
        g = mass_matrix_derivatives(params, q)
        for k in range(N_Q):
            e = np.zeros(N_Q)
            e[k] = h
            fd = (mass_matrix(params, q + e) - mass_matrix(params, q - e)) / (2 * h)
            np.testing.assert_allclose(g[k], fd, atol=1e-8)


def test_coriolis_skew_property_and_centripetal_closed_form(desc, params):
    for _ in range(10):
        q = q_of(random_x())
        qd = RNG.normal(size=N_Q)
        c = coriolis_matrix(params, q, qd)
        h = 1e-6
        mdot = (mass_matrix(params, q + h * qd) - mass_matrix(params, q - h * qd)) / (2 * h)
        skew = mdot - 2 * c
        np.testing.assert_allclose(skew, -skew.T, atol=1e-8)
    # Spinning in place at omega, legs still: the force on p is the centripetal -omega^2 m_tot R c_com.
    x = np.array([0.0, 0.0, 0.4, 0.6, -1.1])
    omega = 1.7
    qd = np.zeros(N_Q)
    qd[2] = omega
    f = coriolis_matrix(params, q_of(x), qd) @ qd
    com = centre_of_mass(spec_point_masses(desc, x[3], x[4]))
    np.testing.assert_allclose(f[:2], -(omega**2) * 9.8 * rot(x[2]) @ com, atol=1e-12)
    assert f[2] == pytest.approx(0.0, abs=1e-12)  # no torque about F_b for a steady spin


# -- constraints ------------------------------------------------------------------------------------


@pytest.mark.parametrize("contact", [ALL_WHEELS, (0, 1, 2), (1, 2, 3), (0, 3)])
def test_lambda_n_is_zero(params, contact):
    for _ in range(20):
        x = random_x()
        lam = constraint_matrix(params.kin, q_of(x), contact)
        assert lam.shape == (2 * len(contact), N_Q)
        assert np.abs(lam @ null_space(params.kin, x, contact)).max() < 1e-12


def test_null_space_rate_matches_finite_differences(params):
    h = 1e-6
    for _ in range(20):
        x, xd = random_x(), RNG.normal(size=5)
        fd = (null_space(params.kin, x + h * xd) - null_space(params.kin, x - h * xd)) / (2 * h)
        np.testing.assert_allclose(null_space_rate(params.kin, x, xd), fd, atol=1e-6)


def test_bx_is_a_transpose_and_a_lifted_wheel_drops_out(params):
    """N^T B picks D_w^T for the wheel torques and I for the legs: B_x = A^T. A lifted wheel: no
    torque into the base and its spin inertia leaves M_x (I_a d_w^T d_w + I_r d_r^T d_r)."""
    li = params.inertias
    for _ in range(10):
        x = random_x()
        full = reduced_dynamics(params, x, np.zeros(5), OFF)
        np.testing.assert_allclose(full.b, actuation_matrix(params.kin, x).T, atol=1e-12)
        lifted = reduced_dynamics(params, x, np.zeros(5), OFF, contact=(0, 1, 2))
        assert not lifted.b[:, 3].any()
        np.testing.assert_allclose(lifted.b[:, [0, 1, 2, 4, 5]], full.b[:, [0, 1, 2, 4, 5]])
        dw, dr = wheel_jacobian(params.kin, x)[3], roller_jacobian(params.kin, x)[3]
        spin = li.wheel_spin * np.outer(dw, dw) + li.roller_spin * np.outer(dr, dr)
        np.testing.assert_allclose(full.m - lifted.m, spin, atol=1e-12)


def test_translation_block_of_mx_by_hand(desc, params):
    """Pure translation v at theta = 0: T = m_tot v^2 / 2 + sum I_a sigma_i'^2 / 2 + sum I_r psi_i'^2 / 2
    with sigma_i' = (v . s_i) / (r_w cos alpha_i), s_i at alpha_i + phi_j (the roller axis), and
    psi_i' = -(v . a_i) / (r_r cos alpha_i), a_i = u(phi_j) the axle."""
    g, li = desc.geometry, params.inertias
    for phi1, phi2 in [(0.0, 0.0), (0.5, -1.2), (math.pi / 2, -math.pi / 2), (2.0, -0.3)]:
        expect = 9.8 * np.eye(2)
        for alpha, leg in zip(g.roller_angles, (0, 0, 1, 1)):
            phi = (phi1, phi2)[leg]
            s = np.array([math.cos(alpha + phi), math.sin(alpha + phi)]) / (g.wheel_radius * math.cos(alpha))
            a = np.array([-math.sin(phi), math.cos(phi)]) / (g.roller_radius * math.cos(alpha))
            expect = expect + li.wheel_spin * np.outer(s, s) + li.roller_spin * np.outer(a, a)
        mx = reduced_dynamics(params, np.array([0, 0, 0, phi1, phi2]), np.zeros(5)).m
        np.testing.assert_allclose(mx[:2, :2], expect, rtol=1e-12, atol=1e-12)
    # at |alpha| = 45 deg each wheel adds I_a * 2 / r_w^2 = 1.15 kg along its roller axis:
    # trace = 2 * 9.8 + 4 * 1.15 + roller terms (4 * I_r * 2 / r_r^2 = 0.08 kg)
    mx = reduced_dynamics(params, np.zeros(5), np.zeros(5)).m
    assert np.trace(mx[:2, :2]) == pytest.approx(2 * 9.8 + 4 * 1.15 + 4 * 0.02, rel=1e-12)


def test_mirror_configurations_give_mirrored_mx(desc, params):
    """Mirroring front to back (x -> -x) maps leg 1 at phi onto leg 2 at -phi and flips each roller's
    hand, so wheel 1 (+45) lands on wheel 4 (-45): the robot with its leg masses swapped.
    x' = P x with P: p_x -> -p_x, theta -> -theta, (phi_1, phi_2) -> (-phi_2, -phi_1)."""
    swapped = desc.masses.model_copy(update={"legs": desc.masses.legs[::-1]})
    mirror_params = DynamicParams.from_description(desc.model_copy(update={"masses": swapped}))
    p = np.zeros((5, 5))
    p[0, 0], p[1, 1], p[2, 2], p[3, 4], p[4, 3] = -1, 1, -1, -1, -1
    for _ in range(10):
        x = random_x()
        mx = reduced_dynamics(params, x, np.zeros(5)).m
        mirrored = reduced_dynamics(mirror_params, p @ x, np.zeros(5)).m
        np.testing.assert_allclose(mx, p.T @ mirrored @ p, atol=1e-12)
    # and with the real (unequal) leg masses the mirror is not exact
    x = np.array([0.0, 0.0, 0.0, 0.3, -1.0])
    assert not np.allclose(reduced_dynamics(params, x, np.zeros(5)).m,
                           p.T @ reduced_dynamics(params, p @ x, np.zeros(5)).m @ p, atol=1e-6)


# -- motion -----------------------------------------------------------------------------------------


def test_energy_conserved_without_friction_or_torque(params):
    """Free motion, friction off, u = 0, legs swinging too: T = x'^T M_x x' / 2 is a constant of
    the motion (M' - 2C skew and N' terms cancel), so RK4 drifts only by its truncation error."""
    x0 = np.array([0.2, -0.1, 0.5, 0.6, -1.4])
    xd0 = np.array([0.15, -0.1, 0.8, 0.9, -0.6])
    t, y = simulate(params, x0, xd0, lambda *_: np.zeros(6), 1.5, 5e-3, OFF)
    energy = np.array([kinetic_energy(params, r[:5], r[5:10]) for r in y])
    assert abs(y[-1, 3] - x0[3]) > 0.3  # the legs really moved (and the drift is not from standing still)
    assert np.abs(energy - energy[0]).max() / energy[0] < 1e-9


def test_friction_dissipates_at_the_rate_xdot_qx_xdot(params):
    """dT/dt = x'^T Q_x x' <= 0 with u = 0 (viscous friction is the only non-conservative force)."""
    fr = ViscousFriction()
    x0, xd0 = np.array([0.0, 0.0, 0.1, 0.8, -0.9]), np.array([0.2, 0.1, 0.5, 0.4, -0.3])
    dt = 1e-3
    t, y = simulate(params, x0, xd0, lambda *_: np.zeros(6), 0.2, dt, fr)
    energy = np.array([kinetic_energy(params, r[:5], r[5:10]) for r in y])
    assert np.all(np.diff(energy) < 0)
    k = len(t) // 2
    rate = (energy[k + 1] - energy[k - 1]) / (2 * dt)
    xm, xdm = y[k, :5], y[k, 5:10]
    assert rate == pytest.approx(float(xdm @ reduced_dynamics(params, xm, xdm, fr).q @ xdm), rel=1e-4)


def test_full_coordinates_with_multipliers_agree_with_the_reduced_dynamics(params):
    """Eq 13 integrated in all 13 coordinates with Lagrange multipliers (no N) against Eq 15: the
    same x, and the wheel and roller rates integrated from it satisfy [D_w; D_r] x' = [sigma'; psi']."""
    fr = ViscousFriction()

    def torques(t, x, xd):
        return np.array([0.3, -0.2, 0.25, 0.1, 0.4, -0.3]) * math.cos(3 * t)

    x0, xd0 = np.array([0.1, 0.0, 0.2, 0.4, -0.8]), np.array([0.1, -0.05, 0.3, 0.2, 0.1])
    dt, duration = 2e-3, 0.6
    t, y = simulate(params, x0, xd0, torques, duration, dt, fr)

    def rhs(t, z):
        q, qd = z[:N_Q], z[N_Q:]
        qdd, _ = constrained_accelerations(params, q, qd, torques(t, q[:5], qd[:5]), fr)
        return np.concatenate([qd, qdd])

    z = np.concatenate([q_of(x0), null_space(params.kin, x0) @ xd0])
    worst_constraint = 0.0
    for s in range(len(t) - 1):
        z = rk4_step(rhs, t[s], z, dt)
        lam = constraint_matrix(params.kin, z[:N_Q])
        worst_constraint = max(worst_constraint, float(np.abs(lam @ z[N_Q:]).max()))
    np.testing.assert_allclose(z[:5], y[-1, :5], atol=1e-9)  # x
    np.testing.assert_allclose(z[N_Q : N_Q + 5], y[-1, 5:10], atol=1e-9)  # x'
    np.testing.assert_allclose(z[5:N_Q], y[-1, 10:], atol=1e-8)  # sigma, psi = integral of [D_w; D_r] x'
    assert worst_constraint < 1e-9  # rad/s, against wheel rates of a few rad/s


def test_stiff_wheel_rate_servo_follows_the_kinematic_forward_map(params):
    """No slip: a wheel-rate servo tau = K (u_v - A x') tracking u_v(t) = A x_k' of a kinematic plan
    (a body twist of 0.2, 0.1 m/s and 0.3 rad/s with the legs opening) moves the dynamic robot along
    x_k = integral of A^+ u_v. Its velocity error is the servo's steady error
    e = (A^T K A)^-1 (M_x x_k'' + C_x x_k' - Q_x x_k'), so the position error stays below
    duration * max |e| (plus margin) and shrinks as 1 / K."""
    kp = params.kin
    v, w, rates = np.array([0.2, 0.1]), 0.3, np.array([0.2, -0.1])
    x0 = np.array([0.0, 0.0, 0.0, math.radians(30), math.radians(-30)])

    def plan(t):
        th = w * t
        p = np.array([math.sin(th) * v[0] + (math.cos(th) - 1) * v[1], (1 - math.cos(th)) * v[0] + math.sin(th) * v[1]])
        x = np.concatenate([p / w, [th], x0[3:] + rates * t])
        xd = np.concatenate([rot(th) @ v, [w], rates])
        xdd = np.concatenate([w * rot(th) @ np.array([-v[1], v[0]]), [0.0, 0.0, 0.0]])
        return x, xd, xdd

    # the plan is the kinematic forward map of its own wheel rates
    xk, xdk, _ = plan(0.4)
    np.testing.assert_allclose(forward_map(actuation_matrix(kp, xk), actuation_matrix(kp, xk) @ xdk), xdk, atol=1e-12)
    duration, dt = 0.6, 1e-3
    errors = {}
    for gain in (2.0, 8.0):
        def servo(t, x, xd, gain=gain):
            xk, xdk, _ = plan(t)
            return gain * (actuation_matrix(kp, xk) @ xdk - actuation_matrix(kp, x) @ xd)

        t, y = simulate(params, x0, plan(0)[1], servo, duration, dt)
        err = np.array([np.abs(y[i, :5] - plan(ti)[0]) for i, ti in enumerate(t)]).max(axis=0)
        steady = 0.0
        for ti in np.linspace(0, duration, 13):
            xk, xdk, xddk = plan(ti)
            r = reduced_dynamics(params, xk, xdk)
            a = actuation_matrix(kp, xk)
            lag = np.linalg.solve(gain * a.T @ a, r.m @ xddk + r.c @ xdk - r.q @ xdk)
            steady = max(steady, float(np.abs(lag).max()))
        assert err.max() < 1.5 * duration * steady
        errors[gain] = err.max()
    assert errors[8.0] < 2e-3  # m and rad, over 0.12 m and 0.18 rad of travel
    assert 2.5 < errors[2.0] / errors[8.0] < 6  # ~ 1 / K: the kinematics is the stiff-servo limit


def test_forward_dynamics_from_rest_is_m_inverse_a_transpose_u(params):
    x = np.array([0.0, 0.0, 0.0, 0.2, -0.4])
    u = np.array([0.5, -0.5, 0.2, 0.1, 0.3, -0.2])
    mx = reduced_dynamics(params, x, np.zeros(5)).m
    np.testing.assert_allclose(forward_dynamics(params, x, np.zeros(5), u),
                               np.linalg.solve(mx, actuation_matrix(params.kin, x).T @ u), atol=1e-12)


# -- bad input --------------------------------------------------------------------------------------


def test_bad_arguments_are_refused(desc, params):
    with pytest.raises(DynamicsError, match="wheels in contact"):
        check_contact((0, 4))
    with pytest.raises(DynamicsError, match="wheels in contact"):
        check_contact((1, 1, 2))
    with pytest.raises(DynamicsError, match="payload"):
        DynamicParams.from_description(desc, payload_kg=-1)
    with pytest.raises(DynamicsError, match="roller mass"):
        DynamicParams.from_description(desc, roller_mass=0)
    with pytest.raises(DynamicsError, match="x must have 5"):
        forward_dynamics(params, np.zeros(4), np.zeros(5), np.zeros(6))
    with pytest.raises(DynamicsError, match="viscous friction wheel"):
        reduced_dynamics(params, np.zeros(5), np.zeros(5), ViscousFriction(wheel=-1.0))
    with pytest.raises(DynamicsError, match="dt > 0"):
        simulate(params, np.zeros(5), np.zeros(5), lambda *_: np.zeros(6), 1.0, 0.0)
