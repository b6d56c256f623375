"""The agent over the parts a robot has (robot_agent.agent.robot): what it does without an arm lift,
ground truth or physics (the hardware today: a servo bus alone), and how it takes readings from a
sensor that produces them in its own thread, as a real driver will.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest

from robot_agent.agent import Agent, Robot, SimClock, SimulatedMirrax
from robot_agent.model import frames
from robot_agent.sensors import LidarScan, Sensor
from robot_agent.servos.sim import SimServoBus
from robot_agent.sim.body import SlipModel
from robot_agent.wire import messages as m


class Wire:
    """Stands in for the agent's Zenoh bus: keeps what is published."""

    def __init__(self) -> None:
        self.published: list[tuple[str, Any]] = []

    def publish(self, topic: str, msg: Any) -> None:
        self.published.append((topic, msg))

    def on(self, topic: str) -> list[Any]:
        return [msg for t, msg in self.published if t == topic]


class ThreadedLidar(Sensor):
    """A driver's shape: scans arrive in its own thread, the loop's poll takes what is there."""

    topic = "scan_front"
    frame = "lidar_front"

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ready: list[LidarScan] = []
        self.fault = ""

    def receive(self, stamp: float, beams: int) -> None:
        scan = LidarScan(stamp, np.full(beams, 1.5), -1.0, 2.0 / (beams - 1), 0.02, 5.6, 0.1)
        with self._lock:
            self._ready.append(scan)

    def poll(self, now: float, joints: frames.JointPositions) -> list[LidarScan]:
        with self._lock:
            ready, self._ready = self._ready, []
        return ready

    def faults(self) -> tuple[str, ...]:
        return (self.fault,) if self.fault else ()


def servo_only(desc, **kwargs) -> tuple[Agent, Wire]:
    clock = SimClock(start=100.0)
    wire = Wire()
    robot = Robot(SimServoBus(desc, clock=clock.now), **kwargs)
    return Agent(desc, robot, clock, wire=wire), wire  # type: ignore[arg-type]


def test_a_robot_with_servos_only_refuses_what_it_lacks(desc):
    agent, wire = servo_only(desc)
    assert agent.pose_source == "odometry"
    agent.run_for(0.6)
    agent.submit("cmd_arm", m.joint_state(["arm_lift"], [0.5]))
    agent.run_for(0.02)
    assert agent.outcome.text == "refused: the arm lift actuator is not connected on this robot"
    agent.submit("cmd_arm", m.joint_state(["pan"], [0.3]))
    agent.run_for(0.02)
    assert agent.outcome.text == "accepted"
    agent.submit("cmd_mode", m.mode_command(pose_source="ground_truth"))
    agent.run_for(0.02)
    assert agent.outcome.text == "refused: ground truth exists only on the simulated robot"
    assert agent.pose_source == "odometry"
    # state and status go out; no sensor, so no scans and no gamma
    assert wire.on("odom") and wire.on("status") and wire.on("tf")
    assert not wire.on("scan_front") and not wire.on("scan_top") and not wire.on("gamma")
    assert m.joint_positions(wire.on("joint_states")[-1])["arm_lift"] == 0.0
    with pytest.raises(ValueError, match="ground truth exists only on the simulated robot"):
        Agent(desc, Robot(SimServoBus(desc)), SimClock(), pose_source="ground_truth")


def test_readings_from_a_sensor_thread_go_out_with_their_stamps_and_its_faults_in_status(desc):
    lidar = ThreadedLidar()
    agent, wire = servo_only(desc, sensors=(lidar,))
    agent.run_for(0.1)
    feeder = threading.Thread(target=lambda: [lidar.receive(100.05 + 0.01 * i, 682) for i in range(3)])
    feeder.start()
    feeder.join()
    agent.run_for(0.02)
    scans = wire.on("scan_front")
    assert [m.header_stamp_s(s) for s in scans] == pytest.approx([100.05, 100.06, 100.07])
    assert {s.header.frame_id for s in scans} == {"lidar_front"} and len(scans[0].ranges) == 682
    lidar.fault = "lidar_front: no reply for 1.0 s"
    agent.run_for(0.3)
    assert "lidar_front: no reply for 1.0 s" in wire.on("status")[-1].faults


def test_gamma_is_placed_with_the_published_pose_not_the_truth(desc, world):
    clock = SimClock()
    sim = SimulatedMirrax(desc, world, clock.now, slip=SlipModel(0.2, 0.0))
    wire = Wire()
    agent = Agent(desc, sim.robot, clock, wire=wire, pose_source="odometry")  # type: ignore[arg-type]
    agent.run_for(0.5)
    for _ in range(20):
        agent.submit("cmd_vel", m.twist(0.0, 0.0, 0.5))
        agent.run_for(0.05)
    agent.run_for(1.5)  # the watchdog stops it: the pose holds still from here
    assert abs(sim.ground_truth[2] - agent.x[2]) > 0.05  # slip: odometry has drifted from the truth
    gamma = wire.on("gamma")[-1]
    assert m.header_stamp_s(gamma) > agent.clock.now() - 0.2
    t = frames.base_in_odom(desc, *agent.x[:3]) @ frames.gamma_in_base(desc, *agent.arm)
    p, q = gamma.detector_pose.position, gamma.detector_pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], t[:3, 3], atol=1e-9)
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], frames.quaternion_xyzw(t[:3, :3]), atol=1e-9)
