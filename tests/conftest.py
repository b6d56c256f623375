"""Shared fixtures: the robot description, its kinematic parameters and the default world."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from e2e import CHROMIUM, ROOT, Robot, wait_until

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


# -- end to end (tests/e2e.py) ----------------------------------------------------------------


@pytest.fixture(scope="session")
def chromium() -> Path:
    """Debian's Chromium (scripts/install-system-deps.sh installs it); the browser tests skip without it."""
    if not CHROMIUM.exists():
        subprocess.run(["bash", str(ROOT / "scripts" / "install-system-deps.sh")], check=False)
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed and could not be installed")
    return CHROMIUM


@pytest.fixture(scope="module")
def playwright():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def robot(demo):
    """The robot of the module's ``demo`` fixture ((url, zenoh endpoint, ...)), heard on its own bus."""
    r = Robot(demo[1])
    wait_until(lambda: r.pose() is not None and r.status is not None, 30, "odom and status from the robot")
    yield r
    r.close()
