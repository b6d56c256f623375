"""The MIRRAX robot description: one validated model of ``assets/mirrax.toml``.

Every other part of the project (kinematics, control, servo layer, simulator, URDF, ground
station) takes its numbers from a :class:`RobotDescription`, never from literals of its own.

>>> desc = load_description()
>>> round(desc.limits.wheel_rate, 2)
12.68
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

# assets/ is installed as the package mirrax_assets (setup.py); a regular package on disk, so
# its files() is a real directory that worlds and message folders can be listed from.
ASSETS_DIR = Path(str(importlib.resources.files("mirrax_assets")))
DEFAULT_DESCRIPTION = ASSETS_DIR / "mirrax.toml"

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vec3 = tuple[float, float, float]


class DescriptionError(ValueError):
    """A robot description file that cannot be used; the message names the file and field."""


class _Model(BaseModel):
    # Unknown keys are typos, not extensions: refuse them so a misspelt field is never ignored.
    model_config = ConfigDict(extra="forbid", frozen=True)


class Range(_Model):
    lo: float
    hi: float

    @model_validator(mode="before")
    @classmethod
    def _from_pair(cls, value: object) -> object:
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                raise ValueError("a range is [low, high]")
            return {"lo": value[0], "hi": value[1]}
        return value

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if not self.lo < self.hi:
            raise ValueError(f"range low {self.lo} must be below high {self.hi}")
        return self

    def contains(self, value: float) -> bool:
        return self.lo <= value <= self.hi

    def clamp(self, value: float) -> float:
        return min(max(value, self.lo), self.hi)


class Geometry(_Model):
    l1: Positive
    l2: Positive
    l3: Positive
    wheel_radius: Positive
    wheel_width: Positive
    wheel_length: Positive
    roller_radius: Positive
    roller_angles_deg: tuple[float, float, float, float]
    tube_width: Positive
    tube_height: Positive
    counter_mass_offset: NonNegative

    @model_validator(mode="after")
    def _inner_before_outer(self) -> Geometry:
        if not self.l2 < self.l3:
            raise ValueError(f"l2 ({self.l2}) is the inner wheel and must be shorter than l3 ({self.l3})")
        for a in self.roller_angles_deg:
            if not 0 < abs(a) < 90:
                raise ValueError(f"roller angle {a} deg must be strictly between 0 and 90 in magnitude")
        return self

    @property
    def roller_angles(self) -> tuple[float, float, float, float]:
        return tuple(math.radians(a) for a in self.roller_angles_deg)  # type: ignore[return-value]

    @property
    def wheel_offsets(self) -> tuple[float, float, float, float]:
        """Distance of wheels 1..4 from their leg joint (wheels 1, 2 on leg 1; 3, 4 on leg 2)."""
        return (self.l3, self.l2, self.l2, self.l3)


class Masses(_Model):
    body_arm: Positive
    # The arm (lever, pan-tilt head, top LiDAR) is part of body_arm (Table I lists them together);
    # its CoM lies arm_com_fraction of the lever's length out from the pivot, along the lever, and
    # arm_com_height above the lever's line (vertical at any lift: the linkage keeps the head upright).
    arm: Positive
    arm_com_fraction: Annotated[float, Field(ge=0, le=1)]
    arm_com_height: NonNegative
    legs: tuple[Positive, Positive]
    wheel: Positive
    joint: Positive
    max_payload: NonNegative

    @model_validator(mode="after")
    def _arm_within_body(self) -> Masses:
        if not self.arm < self.body_arm:
            raise ValueError(f"arm ({self.arm} kg) is part of body_arm and must be lighter than it "
                             f"({self.body_arm} kg)")
        return self

    @property
    def body(self) -> float:
        """The body without the arm (kg)."""
        return self.body_arm - self.arm

    @property
    def total(self) -> float:
        return self.body_arm + sum(self.legs) + 4 * self.wheel + 2 * self.joint


class Limits(_Model):
    leg_1: Range
    leg_2: Range
    max_speed: Positive
    leg_rate: Positive
    arm_lift_deg: Range
    arm_lift_rate_deg: Positive
    pan_deg: Range
    tilt_deg: Range
    pan_tilt_rate_deg: Positive
    straight_line_guard_deg: NonNegative
    # A twist beyond this multiple of the top speed (and of the matching turn rate) is refused
    # outright as nonsense; below it the controller scales the command to the actuator limits.
    command_margin: Annotated[float, Field(ge=1.0)]

    @property
    def legs(self) -> tuple[Range, Range]:
        return (self.leg_1, self.leg_2)


class Arm(_Model):
    pivot: Vec3
    lever_length: Positive
    pan_to_tilt: NonNegative
    tilt_to_sensor: NonNegative
    # The sensor head (pan unit and top LiDAR) as a solid for 3D clearance: a vertical cylinder
    # about the pan axis, head_radius wide and head_height tall from the lever tip.
    head_radius: Positive
    head_height: Positive

    @model_validator(mode="after")
    def _sensor_inside_head(self) -> Arm:
        if not self.pan_to_tilt + self.tilt_to_sensor <= self.head_height:
            raise ValueError(f"the top LiDAR ({self.pan_to_tilt + self.tilt_to_sensor} m above the lever tip) "
                             f"must lie inside the head ({self.head_height} m tall)")
        return self


class Control(_Model):
    rate_hz: Positive
    kp: tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative]
    watchdog_s: Positive
    stationary_wheel_rate: Positive
    stationary_dwell_s: NonNegative
    reconfig_tolerance: Positive
    trajectory_speed: Positive
    trajectory_margin: Positive
    goal_reach_m: Positive  # a go-to-goal farther than this from the robot is refused


class ServoJoint(_Model):
    name: str
    id: Annotated[int, Field(ge=0, le=252)]
    mode: Literal[1, 3, 4]
    gear: Positive


class Servos(_Model):
    model: str  # selects the control table (robot_agent/servos/dynamixel/), checked against model_number
    model_number: int
    protocol: Literal[2.0]
    baud: Annotated[int, Field(gt=0)]
    velocity_unit_rpm: Positive
    ticks_per_turn: Annotated[int, Field(gt=0)]
    current_unit_ma: Positive
    voltage_unit_v: Positive
    max_retries: Annotated[int, Field(ge=0)]
    timeout_ms: Positive
    return_delay_us: Annotated[float, Field(ge=0.0, le=508.0)] = 0.0  # the XM430's 0..254 units of 2 us
    joints: tuple[ServoJoint, ...]

    @model_validator(mode="after")
    def _unique(self) -> Servos:
        ids = [j.id for j in self.joints]
        names = [j.name for j in self.joints]
        if len(set(ids)) != len(ids):
            raise ValueError(f"servo ids must be unique, got {ids}")
        if len(set(names)) != len(names):
            raise ValueError(f"servo joint names must be unique, got {names}")
        return self

    def joint(self, name: str) -> ServoJoint:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"no servo joint named {name!r}")


class ArmLiftController(_Model):
    """The arm lift's motor controller (our choice: the paper names none) and its feedback calibration."""

    controller: Literal["Pololu Jrk G2"]
    baud: Annotated[int, Field(gt=0)]
    device: Annotated[int, Field(ge=0, le=127)]  # Pololu protocol device number (7-bit)
    calibration_deg: tuple[float, float]  # two lever elevations, deg ...
    calibration_counts: tuple[  # ... and the Jrk's Scaled feedback at each (12-bit)
        Annotated[int, Field(ge=0, le=4095)], Annotated[int, Field(ge=0, le=4095)]
    ]
    poll_hz: Positive

    @model_validator(mode="after")
    def _distinct(self) -> ArmLiftController:
        if self.calibration_deg[0] == self.calibration_deg[1]:
            raise ValueError(f"calibration_deg needs two different elevations, got {list(self.calibration_deg)}")
        if self.calibration_counts[0] == self.calibration_counts[1]:
            raise ValueError(f"calibration_counts needs two different counts, got {list(self.calibration_counts)}")
        return self


class Battery(_Model):
    nominal_v: Positive
    empty_v: Positive


class Traction(_Model):
    """The simulator's traction and roll model (robot_agent/model/traction.py): every number is an
    assumption (the paper measures none); see the comments in ``[traction]``."""

    friction: Positive  # Coulomb mu, roller on floor
    roller_resistance: NonNegative  # force / load against the rollers' rolling
    rolling_resistance: NonNegative  # the wheel's own, torque / (load x wheel radius)
    contact_stiffness: Positive  # N/m, each wheel's contact, vertical
    contact_damping_ratio: NonNegative  # of the contacts' roll mode
    radius_per_load: NonNegative  # m/N: rolling radius lost per newton of load above the mean


class Lidar(_Model):
    mount: Literal["leg_2_end", "pan_unit"]
    offset: Vec3 = (0.0, 0.0, 0.0)
    fov_deg: Annotated[float, Field(gt=0, le=360)]
    beams: Annotated[int, Field(ge=2)]
    rate_hz: Positive
    range_m: Range
    noise_m: NonNegative
    dropout: Annotated[float, Field(ge=0, lt=1)]

    @property
    def angle_increment(self) -> float:
        return math.radians(self.fov_deg) / (self.beams - 1)


class GammaDetector(_Model):
    mount: Literal["pan_unit"]
    offset: Vec3
    rate_hz: Positive
    crystal_cm3: Positive
    efficiency: Annotated[float, Field(gt=0, le=1)]
    collimator_fwhm_deg: Annotated[float, Field(gt=0, le=360)]
    off_axis_floor: Annotated[float, Field(ge=0, le=1)]
    background_cps: NonNegative
    dead_time_s: NonNegative


class Sensors(_Model):
    lidar_front: Lidar
    lidar_top: Lidar
    gamma: GammaDetector


class RobotDescription(_Model):
    name: str
    geometry: Geometry
    masses: Masses
    limits: Limits
    arm: Arm
    control: Control
    servos: Servos
    arm_lift: ArmLiftController
    battery: Battery
    traction: Traction
    sensors: Sensors

    @cached_property
    def wheel_rate_limit(self) -> float:
        """Wheel angular rate limit, rad/s, from the top speed at the rim."""
        return self.limits.max_speed / self.geometry.wheel_radius

    @cached_property
    def actuator_limits(self) -> tuple[float, ...]:
        """u_lim for u_v = [sigma_1'..sigma_4', phi_1', phi_2'] (rad/s)."""
        w = self.wheel_rate_limit
        return (w, w, w, w, self.limits.leg_rate, self.limits.leg_rate)


def _describe_error(path: Path, err: ValidationError) -> str:
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "(top level)"
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{path}: field '{where}': {first['msg']}{more}"


def parse_description(text: str, source: str | Path = "<string>") -> RobotDescription:
    """Validate description TOML text; raise :class:`DescriptionError` naming the bad field."""
    path = Path(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DescriptionError(f"{path}: not valid TOML: {exc}") from None
    try:
        return RobotDescription.model_validate(data)
    except ValidationError as exc:
        raise DescriptionError(_describe_error(path, exc)) from None


def load_description(path: str | Path | None = None) -> RobotDescription:
    """Load and validate a robot description (default: ``assets/mirrax.toml``)."""
    path = Path(path) if path is not None else DEFAULT_DESCRIPTION
    if path == DEFAULT_DESCRIPTION:
        return _load_default()
    return _load(path)


def _load(path: Path) -> RobotDescription:
    try:
        text = path.read_text()
    except OSError as exc:
        raise DescriptionError(f"{path}: cannot read robot description: {exc.strerror}") from None
    return parse_description(text, path)


@lru_cache(maxsize=1)
def _load_default() -> RobotDescription:
    return _load(DEFAULT_DESCRIPTION)
