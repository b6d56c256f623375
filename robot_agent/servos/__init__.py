"""Servo I/O: one small interface (:class:`ServoBus`, in :mod:`.bus`) with two buses behind it,
the simulated one (:mod:`.sim`) and the real Dynamixel driver; everything that knows the Dynamixel
device (protocol, units, its control table as data, the driver, a Protocol 2.0 bus emulator on a
pty) is the :mod:`.dynamixel` subpackage.

>>> from robot_agent.servos import open_bus
>>> bus = open_bus("sim")
>>> sorted(bus.read_all())[:2]
['leg_1', 'leg_2']
"""

from robot_agent.servos.bus import (
    BusHealth,
    BusStatus,
    BusUrl,
    BusUrlError,
    Clamp,
    CommandResult,
    GoalError,
    JointGoal,
    JointSpec,
    OperatingMode,
    ServoBus,
    ServoCommandError,
    ServoError,
    ServoFault,
    ServoHealth,
    ServoState,
    ServoTimeoutError,
    WriteResult,
    joint_specs,
    open_bus,
    parse_bus_url,
)
from robot_agent.servos.dynamixel.protocol import HardwareError

__all__ = [
    "BusHealth",
    "BusStatus",
    "BusUrl",
    "BusUrlError",
    "Clamp",
    "CommandResult",
    "GoalError",
    "HardwareError",
    "JointGoal",
    "JointSpec",
    "OperatingMode",
    "ServoBus",
    "ServoCommandError",
    "ServoError",
    "ServoFault",
    "ServoHealth",
    "ServoState",
    "ServoTimeoutError",
    "WriteResult",
    "joint_specs",
    "open_bus",
    "parse_bus_url",
]
