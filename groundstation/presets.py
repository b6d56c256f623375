"""Leg-configuration presets and drive limits of the ground station, as data.

The presets are the configurations the operators use (paper: Reconfiguration; SPEC section 1
for the angle convention): U, trapezoid, Z, the L used to enter a port (one leg along the body)
and the straight line, which the robot only allows in port-transit mode.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict

from robot_agent.description import RobotDescription
from robot_agent.model.geometry import in_straight_line


class LegPreset(BaseModel):
    """A named leg configuration (degrees, SPEC convention)."""

    model_config = ConfigDict(frozen=True)

    label: str
    phi1_deg: float
    phi2_deg: float
    note: str = ""


LEG_PRESETS: tuple[LegPreset, ...] = (
    LegPreset(label="U", phi1_deg=0.0, phi2_deg=0.0, note="widest stance, most stable"),
    LegPreset(label="Trapezoid", phi1_deg=70.0, phi2_deg=-70.0, note="narrower, still well controllable"),
    LegPreset(label="Z", phi1_deg=70.0, phi2_deg=-120.0, note="offset legs"),
    # The paper folds the front leg first to approach a port; the rear leg follows only at the wall.
    LegPreset(label="L (port)", phi1_deg=0.0, phi2_deg=-90.0, note="front leg along the body: approach a port"),
    LegPreset(label="Straight", phi1_deg=90.0, phi2_deg=-90.0, note="port transit only (0.123 m wide)"),
)

PRESETS_BY_LABEL: dict[str, LegPreset] = {p.label: p for p in LEG_PRESETS}


def needs_port_transit(desc: RobotDescription, phi1: float, phi2: float) -> bool:
    """True when (phi1, phi2) rad lies in the straight-line region the agent allows only in
    port-transit mode (both legs within the description's guard of (90, -90) deg)."""
    return in_straight_line(phi1, phi2, math.radians(desc.limits.straight_line_guard_deg))


class DriveLimits(BaseModel):
    """Operator drive limits: the GUI's ranges and the jog steps."""

    model_config = ConfigDict(frozen=True)

    max_linear: float = 0.5  # m/s (the robot's rim limit is 0.78 m/s; the agent scales further)
    max_yaw_rate_deg: float = 60.0  # deg/s
    stream_hz: float = 20.0  # cmd_vel rate while driving (SPEC section 7)
    hold_timeout_s: float = 0.25  # a held button that stops reporting stops the robot after this
    jog_linear_m: float = 0.05  # one jog step in x or y
    jog_yaw_deg: float = 10.0  # one jog step in yaw
    jog_duration_s: float = 0.5  # each jog is a burst of this length


DRIVE_LIMITS = DriveLimits()
