"""Shared fixtures: the robot description and its kinematic parameters."""

from __future__ import annotations

import pytest

from robot_agent.description import RobotDescription, load_description
from robot_agent.model.kinematics import KinematicParams


@pytest.fixture(scope="session")
def desc() -> RobotDescription:
    return load_description()


@pytest.fixture(scope="session")
def kp(desc: RobotDescription) -> KinematicParams:
    return KinematicParams.from_description(desc)
