"""The agent through the real Dynamixel driver, against the bus emulator over a pty.

The same loop as tests/test_agent_sim.py, on the hardware code path: goals leave as Protocol 2.0
sync writes, states come back as sync reads, and the simulated body moves with what was read.
"""

from __future__ import annotations

import time

import pytest
from waiting import until

from robot_agent.agent.clock import WallClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.servos.bus import open_bus
from robot_agent.servos.dynamixel import BusEmulator
from robot_agent.sim.world import load_world
from robot_agent.wire import messages as m

pytestmark = pytest.mark.timeout(60)


def test_agent_drives_through_the_real_driver(desc, tmp_path):
    link = tmp_path / "ttyMIRRAX"
    emulator = BusEmulator(desc, link=link)
    emulator.start()
    bus = open_bus(f"dynamixel:{link}", desc)
    clock = WallClock()
    sim = SimulatedMirrax(desc, load_world(None, desc), clock.now, bus=bus)
    agent = Agent(desc, sim.robot, clock, pose_source="odometry")
    try:
        agent.start()
        x0 = agent.odometry.x.copy()
        # 1.5 s of a held joystick at 0.2 m/s, timed by the clock (a busy machine sends late, not less)
        seen_vx: list[float] = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            agent.submit("cmd_vel", m.twist(0.2, 0.0, 0.0))
            time.sleep(0.05)
            seen_vx.append(agent.odometry.body_twist()[0])
        held_s = time.monotonic() - t0
        # the emulator's servos report velocity in 0.229 rpm units: 0.2 m/s is quantised to ~1 %
        assert any(v == pytest.approx(0.2, rel=0.03) for v in seen_vx), max(seen_vx)
        assert abs(agent.odometry.body_twist()[1]) < 0.01
        # the watchdog stops it (control.watchdog_s after the last twist)
        assert until(lambda: abs(agent.odometry.body_twist()[0]) < 0.01, 10.0), agent.odometry.body_twist()
        moved = agent.odometry.x[0] - x0[0]
        assert 0.2 * 1.5 * 0.5 < moved < 0.2 * (held_s + desc.control.watchdog_s + 0.2), (moved, held_s)
        assert bus.health().status.value == "ok"
        # the wheel servo's goal register holds the rate the controller asked for: zero now
        assert emulator.get(1, "goal_velocity") == 0
    finally:
        agent.stop()
        bus.close()
        emulator.stop()
