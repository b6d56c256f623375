"""The robot's status as typed values: the one list of ``mirrax_msgs/RobotStatus`` fields.

The agent fills a :class:`StatusReport` and sends ``report.to_msg()``; the station and review
read ``StatusReport.from_msg(msg)``. The fields mirror ``assets/msg/RobotStatus.msg`` and
``ServoStatus.msg`` one for one (the header's stamp is ``stamp``), so conversion walks the
dataclass fields instead of naming them again (tests/test_wire_messages.py holds the two lists
against the message definitions).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from robot_agent.wire.messages import (
    ROBOT_STATUS,
    SERVO_STATUS,
    WireError,
    header_stamp_s,
    make_header,
    msg_class,
)

UINT8_MAX = 2**8 - 1
UINT32_MAX = 2**32 - 1


def _check_fits(msgtype: str, what: str, value: int, top: int) -> int:
    if not 0 <= value <= top:
        raise WireError(f"{msgtype}: {what} {value} does not fit uint{top.bit_length()}")
    return int(value)


@dataclass(frozen=True, slots=True)
class ServoReport:
    """One actuator, in joint units (rad, rad/s, A, V, deg C); see ServoStatus.msg."""

    name: str
    id: int  # Dynamixel bus ID, 0 for an actuator off the bus
    position: float = 0.0
    velocity: float = 0.0
    current_a: float = 0.0
    voltage_v: float = 0.0
    temperature_c: float = 0.0
    hardware_error: int = 0  # Hardware Error Status register, as read
    torque_on: bool = False
    fault: str = ""  # "" when healthy

    def to_msg(self) -> Any:
        _check_fits(SERVO_STATUS, "id", self.id, UINT8_MAX)
        _check_fits(SERVO_STATUS, "hardware_error", self.hardware_error, UINT8_MAX)
        return msg_class(SERVO_STATUS)(**_plain_values(self))

    @classmethod
    def from_msg(cls, msg: Any) -> ServoReport:
        return cls(**{f.name: _PLAIN[f.type](getattr(msg, f.name)) for f in dataclasses.fields(cls)})


@dataclass(frozen=True, slots=True)
class StatusReport:
    """What the agent reports about itself (RobotStatus.msg); ``stamp`` is the header's stamp (s)."""

    stamp: float
    mode: str
    estop: bool = False
    port_transit: bool = False
    pose_source: str = ""
    assist: str = ""
    assist_active: bool = False
    assist_step: str = ""
    faults: tuple[str, ...] = ()
    battery_v: float = 0.0
    gsi: float = 0.0
    support_margin_m: float = 0.0
    footprint_width_m: float = 0.0
    last_command: str = ""
    last_outcome: str = ""
    outcome_seq: int = 0
    outcome_repeats: int = 0
    servos: tuple[ServoReport, ...] = ()
    loop_hz: float = 0.0
    loop_jitter_ms: float = 0.0
    localization: str = ""
    match_fitness: float = 0.0
    match_rmse_m: float = 0.0
    pose_std_m: float = 0.0
    pose_std_rad: float = 0.0
    sweeping: bool = False

    def to_msg(self, frame_id: str = "") -> Any:
        _check_fits(ROBOT_STATUS, "outcome_seq", self.outcome_seq, UINT32_MAX)
        values = _plain_values(self, skip=("stamp", "faults", "servos", "outcome_repeats"))
        return msg_class(ROBOT_STATUS)(
            header=make_header(self.stamp, frame_id),
            faults=[str(f) for f in self.faults],
            servos=[s.to_msg() for s in self.servos],
            outcome_repeats=min(int(self.outcome_repeats), UINT32_MAX),  # a count: saturate, not refuse
            **values,
        )

    @classmethod
    def from_msg(cls, msg: Any) -> StatusReport:
        plain = {
            f.name: _PLAIN[f.type](getattr(msg, f.name))
            for f in dataclasses.fields(cls)
            if f.type in _PLAIN and f.name != "stamp"
        }
        return cls(
            stamp=header_stamp_s(msg),
            faults=tuple(str(f) for f in msg.faults),
            servos=tuple(ServoReport.from_msg(s) for s in msg.servos),
            **plain,
        )


# Field annotations are strings (postponed evaluation); the scalar ones name their Python type.
_PLAIN: dict[str, type] = {"str": str, "int": int, "float": float, "bool": bool}


def _plain_values(report: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    return {
        f.name: _PLAIN[f.type](getattr(report, f.name))
        for f in dataclasses.fields(report)
        if f.name not in skip
    }
