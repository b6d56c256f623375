"""The robot agent: the 100 Hz loop (:class:`Agent`) over one robot's parts (:class:`Robot`: the
servo bus, the sensors, the arm lift; ground truth and physics on the simulated robot), command
intake, odometry and clocks; and the simulated MIRRAX (:class:`SimulatedMirrax`), which provides
a simulated implementation of every part.

    robot = SimulatedMirrax(desc, world, clock.now).robot    # or Robot(open_bus(url, desc))
    agent = Agent(desc, robot, clock, wire=bus)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from robot_agent.agent.clock import Clock, Periodic, SimClock, WallClock
from robot_agent.agent.commands import Outcome, Refused
from robot_agent.agent.loop import Agent
from robot_agent.agent.robot import JOINT_NAMES, LEGS, WHEELS, ArmLift, GroundTruth, Physics, Robot

if TYPE_CHECKING:
    from robot_agent.agent.simulated import SimulatedMirrax

__all__ = [
    "JOINT_NAMES",
    "LEGS",
    "WHEELS",
    "Agent",
    "ArmLift",
    "Clock",
    "GroundTruth",
    "Outcome",
    "Periodic",
    "Physics",
    "Refused",
    "Robot",
    "SimClock",
    "SimulatedMirrax",
    "WallClock",
]


def __getattr__(name: str) -> Any:
    # The simulated robot brings the simulator (Open3D, trimesh): loaded when asked for, so the
    # agent on hardware never imports it.
    if name == "SimulatedMirrax":
        from robot_agent.agent.simulated import SimulatedMirrax

        return SimulatedMirrax
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
