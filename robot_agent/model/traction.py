"""Traction and roll of MIRRAX on a flat floor (paper: Mass Balance, Robot Balance, Limited Access
Entry). Pure numpy, no I/O. Plan vectors are in F_b (x forward, y left), heights from F_b's origin,
which is on the axle line, ``wheel_radius`` above the floor. Every coefficient is an assumption of
the description's ``[traction]`` table (the paper measures none).

**Normal loads.** The chassis is a rigid plate on the four wheel contacts (below the wheel centres),
each an equal vertical spring that can only push. Its loads minimise the springs' complementary
energy sum N_i^2 subject to vertical force and both moment balances (sum N_i = W, sum N_i p_i =
W c_p, c_p the centre of pressure) and N_i >= 0. Without the bound that is the minimum-norm
solution, linear in the contact position: N_i = W/n + W (p_i - p_bar)^T S^-1 (c_p - p_bar) with
S = sum (p_i - p_bar)(p_i - p_bar)^T. With it, a contact that would pull lifts off and the rest
carry the load: the optimum is the minimum-norm solution on its own support, so trying every
support (15 for four wheels) and keeping the feasible one of least norm is exact. No feasible
support (c_p outside the contacts' hull) means the robot tips.

**Base motion: the minimum-power principle.** Quasi-static sliding (inertia small against friction:
the runs accelerate at < 0.1 mu g) under velocity-controlled wheels moves the base by the twist
xi = (v_x, v_y, omega) in F_b that minimises the power the contacts dissipate (Peshkin & Sanderson
1988, for Coulomb contacts; its optimality condition is the force and moment balance of the
friction forces):

    P(xi) = sum_i N_i (mu |slip_i(xi)| + c_roller |roll_i(xi)|)

slip_i = (v_i - r_i sigma_i' d_i) . s_i is the contact's velocity along its roller's axis s_i (the
no-slip direction: zero when the wheel holds), roll_i the same along n_i, the rollers' rolling
direction (a Mecanum wheel moving along its own axle turns its rollers, against their bearings'
resistance). v_i is the wheel centre's velocity from xi and the leg rate; r_i the wheel's rolling
radius, r_w at the mean load and smaller by ``radius_per_load`` per newton above it (a loaded
contact is compressed; unequal effective diameters are Borenstein's systematic odometry error,
which the paper cites for its CW/CCW squares). P is convex and piecewise linear, so a minimum lies
where three of its terms vanish together: every such vertex is tried (an exact small LP, no
solver). With c_roller = 0, all four wheels loaded, equal radii (equal loads or radius_per_load = 0)
and rates that a rigid motion explains, P is zero at that motion and nowhere else: exactly the
kinematic forward map x' = A^+ u_v. A lightly loaded wheel slips instead of forcing the others'
rollers round when mu N_i buys less than their resistance costs; if the three wheels left cannot
fix the motion (a three-wheel set with Borisov's determinant 0, as at (45, -45)) the base drifts.
The d'Alembert force m a of the motion the wheels ask for enters as a linear term, P(xi) +
(m a) . xi, whose optimality condition is the floor's forces adding up to m a; it leaves the
kinematic motion alone while the holding wheels' friction can supply it. A demand beyond what the
floor can hold (a servo's step asks for ~6 m/s^2) is capped there: the quasi-static base has no
momentum of its own to lag with, so it still follows the wheels.

**Wheel forces and counter-torque.** A slipping wheel's ground force is mu N_i against its slip,
a rolling roller's c_roller N_i against its rolling; the holding wheels and still rollers share
what is left of m a (the LP's multipliers) in proportion to their capacity, each within it. The
motor holds the wheel against it: tau_i = r_w F_i . d_i, plus the wheel's own rolling resistance
c_rr N_i r_w in the direction it turns. Its reaction -tau_i u_i acts on the chassis about the axle
u_i, which lies along the leg.

**Roll about the support edge.** Near the straight line (90, -90) the axles lie along x_b, along
the long edges of a thin support polygon: the chassis can turn about the pivot edge's axle line
while those wheels turn under it, and the counter-torques' sum about that line rolls it (paper:
"rolling both due to gravity and from the actuators' counter-torque"). One degree of freedom: the
roll rho about e = z x n, n the support polygon's narrowest direction, signed so that e is along
+x_b near the straight line; rho > 0 tips over the support line on the +n side, rho < 0 over the
-n side. About that side's pivot line (at axle height):

    I rho'' = M_drive + G(rho) + M_contact

- M_drive = -sum tau_i u_i . e, the counter-torque.
- G(rho) = -m g H'(rho), gravity, from the CoM's height H above the floor as the chassis rolls on
  its solids: the body and leg tubes (boxes tube_height tall about the axle line) and the wheels
  (cylinders about their axles). While the wheels carry it, G = -m g (d cos rho - h sin rho), d
  the CoM's plan distance inside the pivot line and h its height above it; near the straight line
  a tube's lower edge meets the floor at 12-16 deg (the tubes are 0.10 m tall, the axle 0.0615 m
  up) and the chassis then pivots on it. That meeting is a plastic impact (the rate drops to 0).
- M_contact = max(0, G0 - K rho - C rho'): the far wheels' springs, preloaded by gravity's moment
  at rest G0 (= m g d near the straight line) and only pushing, with the plate's roll stiffness
  K = k sum (w_i - w_bar)^2 (w_i = p_i . n) and damping C = 2 zeta sqrt(K I). A small torque gives
  a small roll, about M / (K - m g h); beyond G0 the far wheels lift and only gravity holds it.

The tipping angle is the top of H (beyond it gravity rolls the robot on); the robot is rolled
over at 90 deg, where the paper finds it can no longer right itself. Limits: tipping about the
short edges is not modelled; the roll does not move the plan pose; the servo loop's reaction to the
chassis turning over its wheels is left out; a pivot wheel whose axle is not along the pivot line
is a cylinder tilting on its tread; I is the point masses' about the pivot line plus the tubes'
own (r^2 / 2), kept when the pivot moves to a tube.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.geometry import convex_hull, outline, signed_margin
from robot_agent.model.kinematics import LEG_OF_WHEEL, N_WHEELS, KinematicParams, leg_direction, wheel_positions

STANDARD_GRAVITY = 9.80665  # m/s^2
ROLLED_OVER_RAD = math.pi / 2  # on its side: beyond this the paper's robot cannot right itself
_EPS_SPEED = 1e-9  # m/s: a slip or roller speed below this is zero
_STAY_WEIGHT = 1e-9  # of mu W: ties between equally cheap motions go to the smaller one
_MAX_SUBSTEPS = 400


class TractionInputError(ValueError):
    """Loads, contacts or rates the traction model cannot take; the message names what was wrong."""


@dataclass(frozen=True, slots=True)
class TractionParams:
    """The ``[traction]`` coefficients (all assumptions; see assets/mirrax.toml)."""

    friction: float  # mu, Coulomb, roller on floor
    roller_resistance: float  # c_roller: force / load against the rollers' rolling
    rolling_resistance: float  # c_rr: the wheel's own, torque / (load r_w)
    contact_stiffness: float  # k, N/m, each contact, vertical
    contact_damping_ratio: float  # zeta of the contacts' roll mode
    radius_per_load: float  # m/N: the rolling radius shrinks with load above the mean

    @classmethod
    def from_description(cls, desc: RobotDescription) -> TractionParams:
        t = desc.traction
        return cls(t.friction, t.roller_resistance, t.rolling_resistance, t.contact_stiffness,
                   t.contact_damping_ratio, t.radius_per_load)


# ------------------------------------------------------------------------------ normal loads


@dataclass(frozen=True, slots=True)
class WheelLoads:
    loads: np.ndarray  # (n,) N, >= 0
    tipping: bool  # the centre of pressure lies outside the contacts: no static balance


def _min_norm_loads(contacts: np.ndarray, weight: float, cop: np.ndarray) -> np.ndarray | None:
    """The minimum-norm loads on ``contacts`` balancing ``weight`` at ``cop``, or None if none do."""
    e = np.vstack([np.ones(len(contacts)), contacts.T])  # rows: sum N, sum N x, sum N y
    f = np.array([weight, weight * cop[0], weight * cop[1]])
    gram = e @ e.T
    if len(contacts) >= 3 and np.linalg.cond(gram) < 1e12:
        loads = e.T @ np.linalg.solve(gram, f)  # the minimum-norm solution, N = E^T (E E^T)^-1 f
    else:  # contacts in a line (or fewer than three): the balance across it has no lever
        loads, *_ = np.linalg.lstsq(e, f, rcond=None)
    if np.linalg.norm(e @ loads - f) > 1e-9 * max(weight, 1.0) * (1.0 + float(np.abs(contacts).max())):
        return None
    return loads


def plate_loads(contacts: np.ndarray, weight: float, cop: np.ndarray) -> WheelLoads:
    """Loads of a rigid plate on equal push-only springs at ``contacts`` (n, 2), carrying ``weight``
    (N) with its centre of pressure at ``cop`` (module docstring). When no support balances it the
    robot tips; the loads are then those at the nearest point of the contacts' hull."""
    pts = np.asarray(contacts, dtype=float)
    cop = np.asarray(cop, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise TractionInputError(f"contacts must be (n >= 1, 2) plan points, got shape {pts.shape}")
    if not (math.isfinite(weight) and weight >= 0) or cop.shape != (2,) or not np.all(np.isfinite(cop)):
        raise TractionInputError(f"weight must be finite and >= 0 and cop a finite plan point, got {weight}, {cop}")
    n = len(pts)
    every = _min_norm_loads(pts, weight, cop)
    if every is not None and every.min() >= 0:  # the unbounded optimum already pushes everywhere
        return WheelLoads(every, False)
    best: np.ndarray | None = None
    for size in range(n, 0, -1):
        for support in itertools.combinations(range(n), size):
            sub = _min_norm_loads(pts[list(support)], weight, cop)
            if sub is None or sub.min() < -1e-9 * max(weight, 1.0):
                continue
            full = np.zeros(n)
            full[list(support)] = np.maximum(sub, 0.0)
            if best is None or full @ full < best @ best:
                best = full
    if best is not None:
        return WheelLoads(best, False)
    return WheelLoads(plate_loads(pts, weight, nearest_in_hull(pts, cop)).loads, True)


def nearest_in_hull(points: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The point of the convex hull of ``points`` nearest to ``p`` (p itself when inside)."""
    hull = convex_hull(points)
    if len(hull) >= 3 and signed_margin(p, hull) >= 0:
        return np.array(p, dtype=float)
    best, dist = hull[0], math.inf
    for i in range(len(hull)):
        a, b = hull[i], hull[(i + 1) % len(hull)]
        ab = b - a
        t = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
        q = a + t * ab
        if np.linalg.norm(p - q) < dist:
            best, dist = q, float(np.linalg.norm(p - q))
    return np.array(best, dtype=float)


def normal_loads(contacts: np.ndarray, com_xy: np.ndarray, weight: float) -> WheelLoads:
    """The static loads with the CoM's plan position as the centre of pressure."""
    return plate_loads(contacts, weight, np.asarray(com_xy, dtype=float))


# ------------------------------------------------------------------------------ contacts


@dataclass(frozen=True, slots=True)
class ContactGeometry:
    """Per-wheel plan vectors of one leg configuration, in F_b."""

    positions: np.ndarray  # (4, 2) wheel centres (contacts below them)
    drive: np.ndarray  # (4, 2) d_i = (cos phi, sin phi)
    axle: np.ndarray  # (4, 2) u_i = (-sin phi, cos phi), along the leg
    roller_axis: np.ndarray  # (4, 2) s_i, at alpha_i from d_i: the no-slip direction
    roller_roll: np.ndarray  # (4, 2) n_i = z x s_i: the rollers' rolling direction
    offsets: np.ndarray  # (4,) distance from the wheel's joint
    wheel_radius: float

    def twist_rows(self, directions: np.ndarray) -> np.ndarray:
        """Rows g_i with g_i . xi = directions_i . v_i(xi), v_i = (v_x - omega y_i, v_y + omega x_i)."""
        p = self.positions
        return np.column_stack([directions[:, 0], directions[:, 1],
                                p[:, 0] * directions[:, 1] - p[:, 1] * directions[:, 0]])


def contact_geometry(kp: KinematicParams, phi1: float, phi2: float) -> ContactGeometry:
    phis = np.array([(phi1, phi2)[LEG_OF_WHEEL[i]] for i in range(N_WHEELS)])
    alpha = np.asarray(kp.alpha)
    b = phis + alpha
    s = np.column_stack([np.cos(b), np.sin(b)])
    return ContactGeometry(
        positions=wheel_positions(kp, phi1, phi2),
        drive=np.column_stack([np.cos(phis), np.sin(phis)]),
        axle=np.array([leg_direction(p) for p in phis]),
        roller_axis=s,
        roller_roll=np.column_stack([-s[:, 1], s[:, 0]]),
        offsets=np.asarray(kp.offsets, dtype=float),
        wheel_radius=kp.wheel_radius,
    )


# ------------------------------------------------------------------------------ base motion


@dataclass(frozen=True, slots=True)
class TractionSolution:
    twist: np.ndarray  # (3,) (v_x, v_y, omega) of F_b, in F_b
    slip: np.ndarray  # (4,) m/s, contact velocity along s_i (0: the wheel holds)
    roller_speed: np.ndarray  # (4,) m/s, contact velocity along n_i
    power: float  # W, the dissipation P at the twist
    load: np.ndarray  # (3,) the d'Alembert load applied, within what friction can hold


_TRIPLES: dict[int, np.ndarray] = {}


def _triples(k: int) -> np.ndarray:
    if k not in _TRIPLES:
        _TRIPLES[k] = np.array(list(itertools.combinations(range(k), 3)), dtype=int).reshape(-1, 3)
    return _TRIPLES[k]


def minimise_weighted_l1(g: np.ndarray, h: np.ndarray, w: np.ndarray, linear: np.ndarray | None = None) -> np.ndarray:
    """argmin over xi in R^3 of sum_k w_k |g_k . xi - h_k| + linear . xi (w > 0, rows g spanning
    R^3, the linear term small enough to keep it bounded), exactly: the minimum of a convex
    piecewise-linear function lies on a vertex, where three of its terms vanish. Ties go to the
    first vertex found."""
    g, h, w = np.asarray(g, dtype=float), np.asarray(h, dtype=float), np.asarray(w, dtype=float)
    lin = np.zeros(3) if linear is None else np.asarray(linear, dtype=float)
    tri = _triples(len(g))
    mats = g[tri]  # (T, 3, 3)
    det = np.linalg.det(mats)
    scale = np.prod(np.linalg.norm(mats, axis=2), axis=1)
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300)
    if not ok.any():
        raise TractionInputError("the contact terms do not constrain all three base velocities")
    vertices = np.linalg.solve(mats[ok], h[tri[ok]][..., None])[..., 0]  # (T', 3)
    cost = np.abs(vertices @ g.T - h) @ w + vertices @ lin
    return vertices[int(np.argmin(cost))]


def within_friction(g: np.ndarray, w: np.ndarray, load: np.ndarray) -> np.ndarray:
    """``load`` scaled down, if need be, to 99% of what the terms can hold. P(xi) + load . xi is
    bounded below iff load lies in the zonotope Z = sum_k w_k [-1, 1] g_k, i.e. iff along every
    facet normal v = g_i x g_j of Z, |load . v| <= sum_k w_k |g_k . v|. Beyond, the floor cannot
    supply the acceleration the wheels ask for, and supplies what it can."""
    pairs = np.array(list(itertools.combinations(range(len(g)), 2)))
    normals = np.cross(g[pairs[:, 0]], g[pairs[:, 1]])
    support = np.abs(normals @ g.T) @ w
    push = np.abs(normals @ load)
    live = support > 1e-12 * max(float(support.max()), 1e-300)
    worst = float(np.max(push[live] / support[live])) if live.any() else 0.0
    return load if worst < 0.99 else load * (0.99 / worst)


def solve_base_twist(geom: ContactGeometry, loads: np.ndarray, wheel_rates: np.ndarray, leg_rates: np.ndarray,
                     params: TractionParams, inertial: np.ndarray | None = None) -> TractionSolution:
    """The base twist by the minimum-power principle (module docstring) for measured wheel rates
    sigma' (rad/s, 4) and leg rates phi' (rad/s, 2). ``inertial`` (F_x, F_y, moment about F_b's
    origin; F_b) is the force the floor must supply to accelerate the base (d'Alembert): it enters
    as the linear term of P(xi) + inertial . xi, whose optimality condition is that balance, capped
    at what friction can hold (:func:`within_friction`)."""
    loads = np.asarray(loads, dtype=float)
    rates = np.asarray(wheel_rates, dtype=float)
    legs = np.asarray(leg_rates, dtype=float)
    if loads.shape != (N_WHEELS,) or rates.shape != (N_WHEELS,) or legs.shape != (2,):
        raise TractionInputError(f"need 4 loads, 4 wheel rates and 2 leg rates, got {loads.shape}, "
                                 f"{rates.shape}, {legs.shape}")
    if not (np.all(np.isfinite(loads)) and np.all(np.isfinite(rates)) and np.all(np.isfinite(legs))):
        raise TractionInputError("loads and rates must be finite")
    if loads.min() < 0:
        raise TractionInputError(f"normal loads must be >= 0, got {loads.tolist()}")
    r = geom.wheel_radius
    # The leg rate moves a wheel along -d_i at its distance from the joint (e_z x l u = -l d).
    v_leg = -(legs[list(LEG_OF_WHEEL)] * geom.offsets)[:, None] * geom.drive
    # A wheel's rolling radius: r_w at the mean load, less under more (Borenstein's unequal wheels).
    radius = r - params.radius_per_load * (loads - loads.mean())
    rim = (radius * rates)[:, None] * geom.drive  # the rim's contact velocity relative to the centre
    rel = v_leg - rim  # contact velocity = v_i(xi) + rel
    g_slip = geom.twist_rows(geom.roller_axis)
    h_slip = -np.sum(rel * geom.roller_axis, axis=1)
    g_roll = geom.twist_rows(geom.roller_roll)
    h_roll = -np.sum(rel * geom.roller_roll, axis=1)
    weight = float(loads.sum())
    reach = float(np.abs(geom.positions).max())
    stay = _STAY_WEIGHT * params.friction * max(weight, 1.0)
    rows = [g_slip, g_roll, np.diag([1.0, 1.0, reach])]
    rhs = [h_slip, h_roll, np.zeros(3)]
    wts = [params.friction * loads, params.roller_resistance * loads, np.full(3, stay)]
    g_all, h_all, w_all = np.vstack(rows), np.concatenate(rhs), np.concatenate(wts)
    use = w_all > 0
    load = np.zeros(3) if inertial is None else within_friction(g_all[use], w_all[use], np.asarray(inertial, float))
    twist = minimise_weighted_l1(g_all[use], h_all[use], w_all[use], load)
    slip = g_slip @ twist - h_slip
    roll = g_roll @ twist - h_roll
    power = float(loads @ (params.friction * np.abs(slip) + params.roller_resistance * np.abs(roll)))
    return TractionSolution(twist, slip, roll, power, load)


@dataclass(frozen=True, slots=True)
class WheelEfforts:
    forces: np.ndarray  # (4, 2) N, the floor's force on each wheel, F_b
    torques: np.ndarray  # (4,) N m, each motor's torque on its wheel about +u_i


def wheel_efforts(geom: ContactGeometry, loads: np.ndarray, solution: TractionSolution, wheel_rates: np.ndarray,
                  params: TractionParams) -> WheelEfforts:
    """Ground forces and motor torques (module docstring): the floor's forces add up to the
    solution's d'Alembert load (F_x, F_y, moment about F_b's origin; F_b)."""
    loads = np.asarray(loads, dtype=float)
    # Eight terms of P: each wheel's slip (capacity mu N) and roller (c_roller N). A moving term's
    # force is its capacity against the motion; the others are reactions, the LP's multipliers:
    # what closes the balance, shared in proportion to capacity and each within it.
    rows = np.vstack([geom.twist_rows(geom.roller_axis), geom.twist_rows(geom.roller_roll)])
    caps = np.concatenate([params.friction * loads, params.roller_resistance * loads])
    speeds = np.concatenate([solution.slip, solution.roller_speed])
    moving = np.abs(speeds) > _EPS_SPEED
    f = np.where(moving, -caps * np.sign(speeds), 0.0)
    free = ~moving & (caps > 0)
    while free.any():  # least-norm reactions; one at its capacity stays there, the rest re-share
        f[free] = 0.0
        need = solution.load - rows.T @ f
        b = rows[free].T  # (3, k): each reaction's (F_x, F_y, moment about F_b's origin)
        share = caps[free]
        trial = share * (b.T @ (np.linalg.pinv((b * share) @ b.T) @ need))
        over = np.abs(trial) > share
        f[free] = np.clip(trial, -share, share)
        if not over.any():
            break
        free[np.flatnonzero(free)[over]] = False
    f_s, f_n = f[:N_WHEELS], f[N_WHEELS:]
    forces = f_s[:, None] * geom.roller_axis + f_n[:, None] * geom.roller_roll
    r = geom.wheel_radius
    turning = np.abs(np.asarray(wheel_rates, dtype=float)) * r > _EPS_SPEED
    hub = np.where(turning, params.rolling_resistance * loads * r * np.sign(wheel_rates), 0.0)
    torques = r * np.sum(forces * geom.drive, axis=1) + hub
    return WheelEfforts(forces, torques)


def counter_torque(axles: np.ndarray, torques: np.ndarray, axis: np.ndarray) -> float:
    """The motors' reaction on the chassis, -sum tau_i u_i, about the plan ``axis`` (unit)."""
    return -float(np.asarray(torques, dtype=float) @ (np.asarray(axles, dtype=float) @ np.asarray(axis)))


# ------------------------------------------------------------------------------ roll

_GRID_STEP_RAD = math.radians(0.05)  # the roll profile is tabulated this finely, 0 to 180 deg


@dataclass(frozen=True, slots=True)
class RollSide:
    """Tipping over the support line on one side (sign +1: rho > 0)."""

    sign: int
    line: float  # the support line's n-coordinate (max or min of p_i . n)
    margin: float  # d: the CoM's plan distance inside the support line, m (negative: beyond it)
    inertia: float  # kg m^2 about the pivot line
    preload: float  # N m: gravity's restoring moment at rho = 0+, what the far contacts carry
    stop_angle: float  # rad: where a tube first touches the floor (pi if none does)
    tipping_angle: float  # rad: the top of the CoM's height profile; beyond it gravity rolls it on
    gravity: np.ndarray  # (G,) N m: gravity's moment at rho = k * grid step, towards tipping positive

    def gravity_moment(self, angle: float) -> float:
        """Gravity's moment at roll ``angle`` >= 0 towards this side (linear between grid points)."""
        x = min(angle / _GRID_STEP_RAD, len(self.gravity) - 1.000001)
        k = int(x)
        return float(self.gravity[k] + (x - k) * (self.gravity[k + 1] - self.gravity[k]))


@dataclass(frozen=True, slots=True)
class RollGeometry:
    normal: np.ndarray  # (2,) n: the support polygon's narrowest direction
    axis: np.ndarray  # (2,) e = z x n, along the long edges (x_b near the straight line)
    com_xy: np.ndarray  # (2,)
    com_height: float  # h above the axle line, m
    mass: float
    stiffness: float  # K, N m/rad: the contacts' roll stiffness
    damping: float  # C, N m s/rad
    plus: RollSide
    minus: RollSide

    def side(self, rho: float, moment: float = 0.0) -> RollSide:
        return self.plus if rho > 0 or (rho == 0 and moment >= 0) else self.minus

    def contact_moment(self, side: RollSide, angle: float, rate: float) -> float:
        """M_contact about the side's pivot line at roll ``angle`` >= 0 towards it."""
        return max(0.0, side.preload - self.stiffness * angle - self.damping * rate)

    def centre_of_pressure(self, rho: float, rate: float) -> np.ndarray:
        """Where the floor's reaction acts at roll rho: on the CoM at rest, on the pivot line with
        the far wheels in the air, in proportion to what the far contacts carry between."""
        side = self.side(rho)
        held = self.contact_moment(side, abs(rho), side.sign * rate)
        share = held / side.preload if side.preload > 0 else 0.0
        across = side.line - side.sign * max(side.margin, 0.0) * share
        return float(self.com_xy @ self.axis) * self.axis + across * self.normal


def narrowest_direction(points: np.ndarray) -> np.ndarray:
    """Unit n across which the points' hull is thinnest (a hull edge's normal, or across a line),
    signed so that e = z x n points along +x (or +y when e is across x)."""
    hull = convex_hull(points)
    if len(hull) < 3:
        d = hull[-1] - hull[0] if len(hull) == 2 else np.array([1.0, 0.0])
        best_n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    else:
        best, best_n = math.inf, np.array([0.0, 1.0])
        for i in range(len(hull)):
            edge = hull[(i + 1) % len(hull)] - hull[i]
            n = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            width = float(np.ptp(hull @ n))
            if width < best - 1e-12:
                best, best_n = width, n
    axis = np.array([-best_n[1], best_n[0]])
    forward = axis[0] > 1e-12 or (abs(axis[0]) <= 1e-12 and axis[1] > 0)
    return best_n if forward else -best_n


@dataclass(frozen=True, slots=True)
class ConvexPart:
    """A solid of the chassis for the roll profile: a box (tube) or a cylinder (wheel), in F_b."""

    centre: np.ndarray  # (3,)
    kind: str  # "box" or "cylinder"
    axes: np.ndarray  # box: (3, 3) unit axes as rows; cylinder: (1, 3) its axis
    half: np.ndarray  # box: (3,) half extents; cylinder: (radius, half width)

    def support(self, u: np.ndarray) -> np.ndarray:
        """h(u) = max over the part of (p - centre) . u, for rows u (G, 3)."""
        dots = np.abs(u @ self.axes.T)
        if self.kind == "box":
            return dots @ self.half
        along = dots[:, 0]
        return self.half[0] * np.sqrt(np.maximum(0.0, 1.0 - along**2)) + self.half[1] * along


def chassis_parts(desc: RobotDescription, phi1: float, phi2: float) -> list[ConvexPart]:
    """The body and leg tubes (boxes, tube_height tall about the axle line) and the four wheels
    (cylinders of wheel_radius and wheel_width along their axles), from the plan outline."""
    g = desc.geometry
    parts = []
    for rect in outline(desc, phi1, phi2):
        centre = np.array([rect.centre[0], rect.centre[1], 0.0])
        d = np.array([rect.direction[0], rect.direction[1], 0.0])
        if rect.name.startswith("wheel"):
            axle = np.array([-d[1], d[0], 0.0])  # a wheel's outline runs along its drive direction
            parts.append(ConvexPart(centre, "cylinder", axle[None, :], np.array([g.wheel_radius, g.wheel_width / 2])))
        else:
            axes = np.array([d, [-d[1], d[0], 0.0], [0.0, 0.0, 1.0]])
            parts.append(ConvexPart(centre, "box", axes, np.array([rect.length, rect.width, g.tube_height]) / 2))
    return parts


def _side_profile(parts: list[ConvexPart], normal: np.ndarray, sign: int, line: float, com: np.ndarray,
                  weight: float) -> tuple[np.ndarray, float, float]:
    """Gravity's moment over the roll grid, the stop angle and the tipping angle for one side.

    Rolled by rho outward over the pivot line, a body point at outward distance delta and height z
    is at z cos rho - delta sin rho: "up" in body coordinates is u_b = cos rho e_z - sin rho n_out,
    each part's lowest point c . u_b - h(u_b), and the CoM stands H(rho) = c_com . u_b - min_parts
    above the floor. Gravity's moment is -m g H'(rho)."""
    rho = np.arange(0.0, math.pi + _GRID_STEP_RAD / 2, _GRID_STEP_RAD)
    n_out = np.array([sign * normal[0], sign * normal[1], 0.0])
    up = np.cos(rho)[:, None] * np.array([0.0, 0.0, 1.0]) - np.sin(rho)[:, None] * n_out
    pivot = sign * line * n_out  # a point of the pivot line (at axle height)

    def height(p: np.ndarray) -> np.ndarray:
        return up @ (p - pivot)

    lowest = np.stack([height(part.centre) - part.support(up) for part in parts])  # (parts, G)
    tube = np.array([part.kind == "box" for part in parts])
    on_tube, on_wheels = lowest[tube].min(axis=0), lowest[~tube].min(axis=0)
    touching = on_tube <= on_wheels
    profile = height(com) - np.minimum(on_tube, on_wheels)
    # Each branch is smooth; differentiating them apart keeps the kink where a tube lands sharp.
    slope = np.where(touching, np.gradient(height(com) - on_tube, _GRID_STEP_RAD),
                     np.gradient(height(com) - on_wheels, _GRID_STEP_RAD))
    moment = -weight * slope
    stop = float(rho[np.argmax(touching)]) if touching.any() else math.pi
    # the first local maximum of H beyond rho = 0: from there gravity rolls it further
    rising = np.diff(profile) > 0
    falls = np.nonzero(rising[:-1] & ~rising[1:])[0]
    tipping = float(rho[falls[0] + 1]) if len(falls) else (0.0 if not rising[0] else math.pi)
    return moment, stop, tipping


def roll_geometry(desc: RobotDescription, phi1: float, phi2: float, masses: list[tuple[float, np.ndarray]],
                  gyration_sq: list[float], params: TractionParams) -> RollGeometry:
    """The roll model at legs (phi1, phi2): point masses (kg, (3,) position in F_b), each with its
    own squared radius of gyration about the roll axis (m^2)."""
    pts = wheel_positions(KinematicParams.from_description(desc), phi1, phi2)
    total = sum(m for m, _ in masses)
    if not total > 0:
        raise TractionInputError(f"the robot's mass must be > 0, got {total}")
    com = sum(m * np.asarray(p, dtype=float) for m, p in masses) / total
    n = narrowest_direction(pts)
    w = pts @ n
    stiffness = params.contact_stiffness * float(np.sum((w - w.mean()) ** 2))
    weight = total * STANDARD_GRAVITY
    parts = chassis_parts(desc, phi1, phi2)
    sides = []
    for sign, line in ((1, float(w.max())), (-1, float(w.min()))):
        inertia = sum(m * ((float(np.asarray(p)[:2] @ n) - line) ** 2 + float(p[2]) ** 2 + k2)
                      for (m, p), k2 in zip(masses, gyration_sq, strict=True))
        moment, stop, tipping = _side_profile(parts, n, sign, line, com, weight)
        margin = sign * (line - float(com[:2] @ n))
        sides.append(RollSide(sign, line, margin, inertia, max(0.0, -float(moment[0])), stop, tipping, moment))
    damping = 2.0 * params.contact_damping_ratio * math.sqrt(stiffness * min(s.inertia for s in sides))
    return RollGeometry(n, np.array([-n[1], n[0]]), com[:2].copy(), float(com[2]), total, stiffness, damping,
                        sides[0], sides[1])


@dataclass(frozen=True, slots=True)
class RollState:
    angle: float = 0.0  # rho, rad, about RollGeometry.axis
    rate: float = 0.0  # rad/s
    rolled_over: bool = False  # latched at |rho| >= 90 deg

    def lifted(self, geometry: RollGeometry) -> bool:
        """The far wheels are off the floor (their springs carry nothing)."""
        side = geometry.side(self.angle)
        return geometry.contact_moment(side, abs(self.angle), side.sign * self.rate) == 0.0


def roll_acceleration(geometry: RollGeometry, rho: float, rate: float, moment: float) -> float:
    """rho'' from the roll equation (module docstring), the drive ``moment`` about +e."""
    side = geometry.side(rho, moment)
    angle, speed = side.sign * rho, side.sign * rate
    held = geometry.contact_moment(side, angle, speed)
    return side.sign * (side.sign * moment + side.gravity_moment(angle) + held) / side.inertia


def step_roll(state: RollState, geometry: RollGeometry, moment: float, dt: float) -> RollState:
    """Advance the roll by dt under a constant drive ``moment`` (semi-implicit Euler, sub-stepped
    well inside the contacts' period). A tube meeting the floor stops the roll dead (a plastic
    impact); a rolled-over robot stays so."""
    if state.rolled_over or dt <= 0:
        return state
    if not math.isfinite(moment):
        raise TractionInputError(f"roll moment must be finite, got {moment}")
    inertia = min(geometry.plus.inertia, geometry.minus.inertia)
    stiff = max(geometry.stiffness, geometry.mass * STANDARD_GRAVITY * 0.1, 1e-9)  # 0.1 m: a tube's lever
    n = min(_MAX_SUBSTEPS, max(1, math.ceil(dt * math.sqrt(stiff / inertia) / 0.1)))
    h = dt / n
    rho, rate = state.angle, state.rate
    for _ in range(n):
        side = geometry.side(rho, moment)
        acc = roll_acceleration(geometry, rho, rate, moment)
        if rate == 0.0 and side.sign * rho == side.stop_angle:
            # Leaning on a tube's edge: it pivots over the edge only if the moment beats gravity
            # there, and leaves it only if the moment lets go; otherwise the edge holds it.
            over = roll_acceleration(geometry, rho + side.sign * _GRID_STEP_RAD, 0.0, moment)
            back = roll_acceleration(geometry, rho - side.sign * _GRID_STEP_RAD, 0.0, moment)
            if side.sign * over > 0:
                acc = over
            elif side.sign * back < 0:
                acc = back
            else:
                continue
        rate += h * acc
        before = side.sign * rho
        rho += h * rate
        if before < side.stop_angle <= side.sign * rho:  # the tube meets the floor: a plastic impact
            rho, rate = side.sign * side.stop_angle, 0.0
        if abs(rho) >= ROLLED_OVER_RAD:
            return RollState(math.copysign(ROLLED_OVER_RAD, rho), 0.0, True)
    return RollState(rho, rate, False)
