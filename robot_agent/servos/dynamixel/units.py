"""Pure conversions between servo register units and joint units.

Gearing (description ``servos.joints[].gear``) is joint motion per servo motion: a wheel turns
``gear`` x the servo (3), a leg joint ``gear`` x the servo (1/3). Positions are ticks
(``ticks_per_turn`` per servo turn) about a per-joint ``zero_ticks`` (the homing offset: the tick
reading at joint zero); velocities are ``velocity_unit_rpm`` per unit; current
``current_unit_ma`` per unit (signed 16 bit); input voltage ``voltage_unit_v`` per unit;
temperature is whole degrees Celsius. Every factor comes from the robot description.

>>> from robot_agent.description import load_description
>>> u = ServoUnits.from_description(load_description())
>>> leg = JointConversion(u, gear=1 / 3, zero_ticks=0)
>>> leg.joint_to_ticks(1.0)
1956
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robot_agent.description import RobotDescription, Servos
from robot_agent.servos.dynamixel.protocol import BUS_WATCHDOG_MAX, BUS_WATCHDOG_UNIT_S

SECONDS_PER_MINUTE = 60.0
MA_PER_A = 1000.0


def to_signed(value: int, size_bytes: int) -> int:
    """Reinterpret an unsigned register value of ``size_bytes`` as two's complement."""
    bits = 8 * size_bytes
    value &= (1 << bits) - 1
    return value - (1 << bits) if value & (1 << (bits - 1)) else value


def to_unsigned(value: int, size_bytes: int) -> int:
    """The register encoding of a signed (or unsigned) ``value`` in ``size_bytes``."""
    bits = 8 * size_bytes
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise OverflowError(f"{value} does not fit in {size_bytes} bytes")
    return value & ((1 << bits) - 1)


def bus_watchdog_units(seconds: float) -> int:
    """Bus Watchdog (98) setting for ``seconds`` (units of 20 ms); ValueError outside 1..127 units."""
    units = round(seconds / BUS_WATCHDOG_UNIT_S)
    if not 1 <= units <= BUS_WATCHDOG_MAX:
        raise ValueError(
            f"a bus watchdog of {seconds:g} s is {units} units of {BUS_WATCHDOG_UNIT_S * 1000:g} ms; "
            f"the XM430 takes 1 to {BUS_WATCHDOG_MAX}"
        )
    return units


def rpm_to_rad_s(rpm: float) -> float:
    return rpm * math.tau / SECONDS_PER_MINUTE


@dataclass(frozen=True)
class ServoUnits:
    """Register unit sizes of the servo model (XM430-W350-T), from the description."""

    ticks_per_turn: int
    velocity_unit_rpm: float
    current_unit_ma: float
    voltage_unit_v: float

    @classmethod
    def from_description(cls, desc: RobotDescription | Servos) -> ServoUnits:
        s = desc.servos if isinstance(desc, RobotDescription) else desc
        return cls(s.ticks_per_turn, s.velocity_unit_rpm, s.current_unit_ma, s.voltage_unit_v)

    @property
    def rad_per_tick(self) -> float:
        return math.tau / self.ticks_per_turn

    @property
    def rad_s_per_velocity_unit(self) -> float:
        return rpm_to_rad_s(self.velocity_unit_rpm)

    def current_to_amps(self, raw: int) -> float:
        """Present/Goal Current register (signed 16-bit value) to amperes."""
        return raw * self.current_unit_ma / MA_PER_A

    def amps_to_current(self, amps: float) -> int:
        return round(amps * MA_PER_A / self.current_unit_ma)

    def voltage_to_volts(self, raw: int) -> float:
        return raw * self.voltage_unit_v

    def volts_to_voltage(self, volts: float) -> int:
        return round(volts / self.voltage_unit_v)

    def servo_rad_s_to_velocity(self, rad_s: float) -> int:
        return round(rad_s / self.rad_s_per_velocity_unit)

    def velocity_to_servo_rad_s(self, units: int) -> float:
        return units * self.rad_s_per_velocity_unit

    def velocity_limit_units(self, servo_rad_s: float) -> int:
        """Smallest Velocity Limit (units) that allows ``servo_rad_s``."""
        return math.ceil(servo_rad_s / self.rad_s_per_velocity_unit - 1e-9)


@dataclass(frozen=True)
class JointConversion:
    """Joint units <-> register units for one servo: gearing and homing offset applied."""

    units: ServoUnits
    gear: float
    zero_ticks: int = 0

    def joint_to_ticks(self, rad: float) -> int:
        return round(rad / self.gear / self.units.rad_per_tick) + self.zero_ticks

    def ticks_to_joint(self, ticks: int) -> float:
        return (ticks - self.zero_ticks) * self.units.rad_per_tick * self.gear

    def joint_rate_to_velocity(self, rad_s: float) -> int:
        return self.units.servo_rad_s_to_velocity(rad_s / self.gear)

    def velocity_to_joint_rate(self, units: int) -> float:
        return self.units.velocity_to_servo_rad_s(units) * self.gear

    def joint_rate_limit_units(self, rad_s: float) -> int:
        return self.units.velocity_limit_units(abs(rad_s) / self.gear)
