"""Shared fixtures: the robot description, its kinematic parameters and the default world."""

from __future__ import annotations

import pytest

from robot_agent.description import RobotDescription, load_description
from robot_agent.model.kinematics import KinematicParams
from robot_agent.sim.world import World, load_world


@pytest.fixture(scope="session")
def desc() -> RobotDescription:
    return load_description()


@pytest.fixture(scope="session")
def kp(desc: RobotDescription) -> KinematicParams:
    return KinematicParams.from_description(desc)


@pytest.fixture(scope="session")
def world(desc: RobotDescription) -> World:
    return load_world(None, desc)
