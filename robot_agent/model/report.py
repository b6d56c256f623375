"""The model report of one configuration: the numbers behind ``mirrax model --json``.

Kept pure (no printing) so the CLI, the ground station's configuration preview and the tests
all share one computation.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict

from robot_agent.description import RobotDescription
from robot_agent.model import geometry
from robot_agent.model.controllability import controllability
from robot_agent.model.kinematics import KinematicParams, actuation_matrix


class ConfigurationError(ValueError):
    """Leg angles the robot cannot take; the message names the leg, the value and the limit."""


class ModelReport(BaseModel):
    """Kinematic, controllability and balance figures at one leg configuration (theta = 0, F_b)."""

    model_config = ConfigDict(frozen=True)

    legs_deg: tuple[float, float]
    lift_deg: float  # the arm's lever elevation
    payload_kg: float  # on the lever's end
    A: list[list[float]]
    gsi: dict[str, float]
    gsi_min: float
    det: dict[str, float]
    det_min: float
    det_max: float
    footprint_width_m: float
    com_xy_m: tuple[float, float]
    com_z_m: float  # CoM height above F_b's origin (the axle line, wheel_radius above the floor)
    geometric_centre_xy_m: tuple[float, float]
    support_margin_m: float
    # Equal mass on each leg end that puts the CoM on F_r: null when it cannot be done that way
    # (counter_mass_status "cannot_balance"), 0 when already "balanced"; the reason says which.
    counter_mass_per_leg_kg: float | None
    counter_mass_status: geometry.CounterMassStatus
    counter_mass_residual_m: float
    counter_mass_reason: str


def check_legs(desc: RobotDescription, phi1: float, phi2: float) -> None:
    """Raise :class:`ConfigurationError` if either angle is outside its joint limit (rad)."""
    for i, (phi, lim) in enumerate(zip((phi1, phi2), desc.limits.legs), start=1):
        if not math.isfinite(phi):
            raise ConfigurationError(f"leg {i} angle is not a finite number")
        if not lim.contains(phi):
            raise ConfigurationError(
                f"leg {i} at {math.degrees(phi):.1f} deg is outside its joint limit "
                f"[{math.degrees(lim.lo):.1f}, {math.degrees(lim.hi):.1f}] deg"
            )


def model_report(desc: RobotDescription, phi1: float, phi2: float, payload_kg: float = 0.0, *,
                 lift_rad: float = 0.0) -> ModelReport:
    """Everything ``mirrax model`` reports, for legs (phi1, phi2) and arm lift in rad.

    Raises :class:`ConfigurationError` for legs outside their limits, a lift outside its limit or a
    payload outside [0, max_payload] (the message names the value).
    """
    check_legs(desc, phi1, phi2)
    try:
        bal = geometry.balance(desc, phi1, phi2, lift_rad=lift_rad, payload_kg=payload_kg)
        counter = geometry.counter_mass_per_leg(desc, phi1, phi2, lift_rad=lift_rad, payload_kg=payload_kg)
    except geometry.MassInputError as exc:
        raise ConfigurationError(str(exc)) from None
    kp = KinematicParams.from_description(desc)
    a = actuation_matrix(kp, np.array([0.0, 0.0, 0.0, phi1, phi2]), "base")
    c = controllability(kp, phi1, phi2)
    return ModelReport(
        legs_deg=(math.degrees(phi1), math.degrees(phi2)),
        lift_deg=math.degrees(lift_rad),
        payload_kg=payload_kg,
        A=a.tolist(),
        gsi=c.gsi,
        gsi_min=c.gsi_min,
        det=c.det,
        det_min=c.det_min,
        det_max=c.det_max,
        footprint_width_m=geometry.footprint_width(desc, phi1, phi2),
        com_xy_m=tuple(bal.com_xy.tolist()),
        com_z_m=float(bal.com[2]),
        geometric_centre_xy_m=tuple(bal.geometric_centre_xy.tolist()),
        support_margin_m=bal.support_margin,
        counter_mass_per_leg_kg=counter.kg_per_leg,
        counter_mass_status=counter.status,
        counter_mass_residual_m=counter.residual_m,
        counter_mass_reason=counter.reason,
    )
