"""The simulated MIRRAX body: ground-truth motion on the floor from the servos' measured rates.

The servo layer (simulated or emulated) turns goals into measured wheel rates and leg angles;
this module moves the robot with them through the forward map, the way the real robot's wheels
move it. Slip and noise act on the truth only, so wheel odometry, which sees the clean measured
rates, drifts from it as on hardware. The robot may not pass through the world's solids (checked
in 3D by the caller's collision check, robot_agent.sim.clearance): a step that would end in a
collision is not taken, and the solids hit are reported.

Traction (opt-in, ``traction=TractionOptions(...)``; robot_agent.model.traction): instead of the
forward map, the base moves by the minimum-power twist of friction-limited wheels whose normal
loads come from the CoM (robot_agent.model.geometry.mass_properties at the legs, the arm's lift,
payload and counter-mass) and the roll state; the motors' counter-torque then rolls the chassis
about its support edge. After each step :attr:`SimulatedBody.roll` (rad), ``wheel_loads`` (N),
``wheel_slips`` (m/s) and ``rolled_over`` say what happened. A rolled-over robot's base no longer
moves (it lies on its side; the paper's robot cannot right itself from there). With every wheel
loaded, rates a rigid motion explains, ``roller_resistance`` 0 and equal rolling radii
(``radius_per_load`` 0) the motion is the forward map's. The roll is not in
:meth:`SimulatedBody.pose` (x is planar) nor in the collision check; it is reported beside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model import traction as tr
from robot_agent.model.geometry import mass_properties
from robot_agent.model.kinematics import KinematicParams, actuation_matrix, forward_map_least_squares

# Given a pose x = [p_x, p_y, theta, phi_1, phi_2] in F_I, the names of the solids the robot touches there.
CollisionCheck = Callable[[np.ndarray], list[str]]


@dataclass(slots=True)
class SlipModel:
    """Per-wheel effective rate = rate * (1 - slip) + N(0, noise * |rate|), drawn every step."""

    slip: float = 0.0
    noise: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.slip < 1.0:
            raise ValueError(f"slip must be in [0, 1), got {self.slip}")
        if self.noise < 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")


@dataclass(frozen=True, slots=True)
class TractionOptions:
    """Opt-in traction and roll: the coefficients, and what the robot carries (kg)."""

    params: tr.TractionParams
    payload_kg: float = 0.0  # on the arm's lever end
    counter_mass_kg: float = 0.0  # per leg, at each leg's end

    @classmethod
    def from_description(cls, desc: RobotDescription, *, payload_kg: float = 0.0,
                         counter_mass_kg: float = 0.0) -> TractionOptions:
        options = cls(tr.TractionParams.from_description(desc), payload_kg, counter_mass_kg)
        mass_properties(desc, 0.0, 0.0, payload_kg=payload_kg, counter_mass_kg=counter_mass_kg)  # checks both
        return options


# Squared radius of gyration of a tube about its own axis (solid cylinder: r^2 / 2), for the
# point masses that are tubes; wheels turn about their axles under a rolling chassis (none).
def _gyration_sq(desc: RobotDescription, name: str) -> float:
    tube = name.startswith(("body", "leg", "joint"))
    return (desc.geometry.tube_width / 2) ** 2 / 2 if tube else 0.0


@dataclass(frozen=True, slots=True)
class _Configuration:
    """What the traction model needs at one set of legs and arm lift (cached between steps)."""

    contacts: tr.ContactGeometry
    roll: tr.RollGeometry
    weight: float  # N
    mass: float  # kg
    yaw_inertia: float  # kg m^2 about the CoM's vertical
    forward_map: np.ndarray  # (5, 6): A^+ at theta = 0, the twist in F_b the wheel rates ask for


@dataclass(slots=True)
class StepResult:
    collided_with: list[str] = field(default_factory=list)

    @property
    def collided(self) -> bool:
        return bool(self.collided_with)


class SimulatedBody:
    """Ground truth x, advanced by :meth:`step` from measured wheel rates and leg angles."""

    def __init__(
        self,
        desc: RobotDescription,
        start: np.ndarray,
        collides: CollisionCheck | None = None,
        slip: SlipModel | None = None,
        rng: np.random.Generator | None = None,
        traction: TractionOptions | None = None,
        arm_lift: Callable[[], float] | None = None,
    ) -> None:
        self.desc = desc
        self.kp = KinematicParams.from_description(desc)
        self.x = np.array(start, dtype=float)
        if self.x.shape != (5,):
            raise ValueError(f"start pose must be [p_x, p_y, theta, phi_1, phi_2], got shape {self.x.shape}")
        self.collides = collides
        self.slip = slip or SlipModel()
        self.rng = rng or np.random.default_rng(0)
        self.last_collision: list[str] = []
        self.traction = traction
        self.arm_lift = arm_lift or (lambda: 0.0)  # the lever's elevation, rad
        self.roll_state = tr.RollState()
        self.wheel_loads: np.ndarray | None = None  # N, after a traction step
        self.wheel_slips: np.ndarray | None = None  # m/s along each roller's axis
        self.wheel_torques: np.ndarray | None = None  # N m, each motor on its wheel
        self.roll_moment = 0.0  # N m, the counter-torque about the roll axis last step
        self._twist = np.zeros(3)  # last base twist in F_b, for the d'Alembert force
        self._config_key: tuple[float, float, float] | None = None
        self._config: _Configuration | None = None

    @property
    def roll(self) -> float:
        """The chassis' roll about its support edge (rad; 0 without traction)."""
        return self.roll_state.angle

    @property
    def rolled_over(self) -> bool:
        return self.roll_state.rolled_over

    def configuration(self, phi1: float, phi2: float) -> _Configuration:
        """The traction model's view of the robot at these legs and the arm's present lift."""
        assert self.traction is not None
        key = (phi1, phi2, float(self.arm_lift()))
        if key != self._config_key or self._config is None:
            opt = self.traction
            props = mass_properties(self.desc, phi1, phi2, lift_rad=key[2], payload_kg=opt.payload_kg,
                                    counter_mass_kg=opt.counter_mass_kg)
            contacts = tr.contact_geometry(self.kp, phi1, phi2)
            masses = [(pm.mass, pm.position) for pm in props.masses]
            gyration = [_gyration_sq(self.desc, pm.name) for pm in props.masses]
            roll = tr.roll_geometry(self.desc, phi1, phi2, masses, gyration, opt.params)
            yaw = sum(pm.mass * float(np.sum((pm.position[:2] - props.com[:2]) ** 2)) for pm in props.masses)
            a_base = np.linalg.pinv(actuation_matrix(self.kp, np.array([0.0, 0.0, 0.0, phi1, phi2])))
            self._config = _Configuration(contacts, roll, props.total_kg * tr.STANDARD_GRAVITY, props.total_kg, yaw,
                                          a_base)
            self._config_key = key
        return self._config

    def pose(self) -> np.ndarray:
        """The ground truth x = [p_x, p_y, theta, phi_1, phi_2] in F_I (a copy)."""
        return self.x.copy()

    def step(self, dt: float, wheel_rates: np.ndarray, leg_angles: np.ndarray, leg_rates: np.ndarray) -> StepResult:
        """Move by dt seconds. Legs follow their measured angles; the base follows the wheels."""
        w = np.asarray(wheel_rates, dtype=float)
        if self.slip.slip or self.slip.noise:
            w = w * (1.0 - self.slip.slip) + self.rng.normal(0.0, 1.0, 4) * self.slip.noise * np.abs(w)
        legs = np.asarray(leg_angles, dtype=float)
        # The legs' motion over this step, not their rate at its end: a servo read at the end of the
        # tick is a step ahead of what moved the wheels about their joints (it shows with fast servos).
        leg_step = (legs - self.x[3:]) / dt if dt > 0 else np.asarray(leg_rates, dtype=float)
        u = np.concatenate([w, leg_step])
        # Mid-point configuration: the Jacobian changes with theta and the legs during the step.
        mid = self.x.copy()
        mid[3:] = (self.x[3:] + legs) / 2
        if self.traction is not None:
            xdot = self._traction_rates(dt, mid, w, leg_step)
        else:
            xdot, _ = forward_map_least_squares(actuation_matrix(self.kp, mid), u)
            mid[2] = self.x[2] + xdot[2] * dt / 2
            xdot, _ = forward_map_least_squares(actuation_matrix(self.kp, mid), u)
        new = self.x.copy()
        new[:3] += xdot[:3] * dt
        new[2] = math.remainder(new[2], math.tau)
        new[3:] = leg_angles
        hit = self.collides(new) if self.collides else []
        if hit:
            # The body stops against the obstacle; the legs are where the servos say they are
            # (a leg swung into a wall is reported the same way and the base does not move).
            new[:3] = self.x[:3]
        self.x = new
        self.last_collision = hit
        return StepResult(hit)

    def _traction_rates(self, dt: float, mid: np.ndarray, wheel_rates: np.ndarray, leg_rates: np.ndarray) -> np.ndarray:
        """x' (inertial) by the traction model at the mid-point legs; updates loads, slips and roll."""
        cfg = self.configuration(float(mid[3]), float(mid[4]))
        if self.roll_state.rolled_over:  # on its side: the wheels no longer carry it
            self.wheel_loads = np.zeros(4)
            self.wheel_slips = np.zeros(4)
            self.wheel_torques = np.zeros(4)
            self.roll_moment = 0.0
            self._twist = np.zeros(3)
            return np.zeros(5)
        params = self.traction.params  # type: ignore[union-attr]
        cop = cfg.roll.centre_of_pressure(self.roll_state.angle, self.roll_state.rate)
        loads = tr.plate_loads(cfg.contacts.positions, cfg.weight, cop).loads
        # d'Alembert: the force the floor must supply for the motion the wheels ask for (the forward
        # map's twist, whose rates are smooth: the servos are first order), a = v' + omega x v in F_b,
        # at the CoM: (m a, m c x a + I_c omega').
        wanted = cfg.forward_map @ np.concatenate([wheel_rates, leg_rates])
        inertial = self._inertial_force(cfg, wanted[:3], dt)
        sol = tr.solve_base_twist(cfg.contacts, loads, wheel_rates, leg_rates, params, inertial)
        vx, vy, wz = sol.twist
        efforts = tr.wheel_efforts(cfg.contacts, loads, sol, wheel_rates, params)
        self.roll_moment = tr.counter_torque(cfg.contacts.axle, efforts.torques, cfg.roll.axis)
        self.roll_state = tr.step_roll(self.roll_state, cfg.roll, self.roll_moment, dt)
        self.wheel_loads, self.wheel_slips, self.wheel_torques = loads, sol.slip, efforts.torques
        heading = self.x[2] + wz * dt / 2
        c, s = math.cos(heading), math.sin(heading)
        return np.array([c * vx - s * vy, s * vx + c * vy, wz, 0.0, 0.0])

    def _inertial_force(self, cfg: _Configuration, twist: np.ndarray, dt: float) -> np.ndarray:
        prev, self._twist = self._twist, twist.copy()
        if dt <= 0:
            return np.zeros(3)
        vx, vy, wz = twist
        ax, ay = (twist[0] - prev[0]) / dt - wz * vy, (twist[1] - prev[1]) / dt + wz * vx
        c = cfg.roll.com_xy
        moment = cfg.mass * (c[0] * ay - c[1] * ax) + cfg.yaw_inertia * (twist[2] - prev[2]) / dt
        return np.array([cfg.mass * ax, cfg.mass * ay, moment])
