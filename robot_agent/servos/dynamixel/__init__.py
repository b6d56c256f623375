"""Dynamixel servos (Protocol 2.0, the XM430-W350-T): everything that knows the device.

- :mod:`.protocol`: the packet format (CRC, byte stuffing, parser), status and hardware error bits;
- :mod:`.units`: register units <-> joint units (rad, rad/s, A, V), from the description;
- :mod:`.control_table`: the model's control table, kept as data (``xm430_w350_t.toml``), the one
  copy both the driver and the emulator read;
- :mod:`.servo_model`: the first-order motion model and parameters of a simulated XM430, shared
  by the emulator and :mod:`robot_agent.servos.sim`;
- :mod:`.register_io` and :mod:`.driver`: the real bus (:class:`DynamixelBus`) on the vendor SDK;
- :mod:`.emulated_servo` and :mod:`.emulator`: a bus of emulated servos on a pty (:class:`BusEmulator`).

Names are loaded on first use (PEP 562): the servo interface (:mod:`robot_agent.servos.bus`)
imports this package's protocol, and the driver imports the interface, so this package must not
import the driver when it loads; it also keeps the vendor SDK unloaded for the simulated bus.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from robot_agent.servos.dynamixel.control_table import (
        ControlTable,
        ControlTableError,
        Register,
        control_table_for,
        load_control_table,
    )
    from robot_agent.servos.dynamixel.driver import DynamixelBus
    from robot_agent.servos.dynamixel.emulated_servo import EmulatedServo, WatchdogTrip
    from robot_agent.servos.dynamixel.emulator import BusEmulator, EmulatorError, EmulatorStats, parse_ids
    from robot_agent.servos.dynamixel.register_io import RegisterIO, TimedPortHandler

_WHERE = {
    "ControlTable": "control_table",
    "ControlTableError": "control_table",
    "Register": "control_table",
    "control_table_for": "control_table",
    "load_control_table": "control_table",
    "DynamixelBus": "driver",
    "RegisterIO": "register_io",
    "TimedPortHandler": "register_io",
    "BusEmulator": "emulator",
    "EmulatorError": "emulator",
    "EmulatorStats": "emulator",
    "parse_ids": "emulator",
    "EmulatedServo": "emulated_servo",
    "WatchdogTrip": "emulated_servo",
}

__all__ = [
    "BusEmulator",
    "ControlTable",
    "ControlTableError",
    "DynamixelBus",
    "EmulatedServo",
    "EmulatorError",
    "EmulatorStats",
    "Register",
    "RegisterIO",
    "TimedPortHandler",
    "WatchdogTrip",
    "control_table_for",
    "load_control_table",
    "parse_ids",
]
assert set(__all__) == set(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
