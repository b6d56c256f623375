"""The agent on a real Zenoh session on loopback, a test client on another: telemetry, commands.

The agent runs its loop in real time (a simulated clock at scale 1) against the simulated robot.
"""

from __future__ import annotations

import math
import threading
import time
import xml.etree.ElementTree as ET
from collections import defaultdict

import numpy as np
import pytest
from waiting import until

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.model.tf_tree import fixed_transforms, joint_tree
from robot_agent.model.urdf import build_urdf
from robot_agent.wire import messages as m
from robot_agent.wire.keys import nominal_rate_hz
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.timeout(60)
TELEMETRY = ("odom", "joint_states", "tf", "scan_front", "scan_top", "gamma", "status")


class Recorder:
    """Every message per topic with its arrival time."""

    def __init__(self, client: Bus) -> None:
        self.lock = threading.Lock()
        self.msgs: dict[str, list[tuple[float, object]]] = defaultdict(list)
        for topic in TELEMETRY:
            client.subscribe(topic, lambda msg, _raw, topic=topic: self._add(topic, msg))

    def _add(self, topic: str, msg: object) -> None:
        with self.lock:
            self.msgs[topic].append((time.monotonic(), msg))

    def last(self, topic: str):
        with self.lock:
            return self.msgs[topic][-1][1] if self.msgs[topic] else None

    def count_between(self, topic: str, t0: float, t1: float) -> int:
        with self.lock:
            return sum(1 for t, _ in self.msgs[topic] if t0 <= t < t1)

    def wait(self, topic: str, pred, timeout: float = 5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.last(topic)
            if msg is not None and pred(msg):
                return msg
            time.sleep(0.01)
        raise AssertionError(f"no {topic} message matched within {timeout} s; last: {self.last(topic)}")


@pytest.fixture
def running(desc, world):
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    clock = SimClock(start=1000.0, time_scale=1.0)
    sim = SimulatedMirrax(desc, world, clock.now)
    wire = Bus.open(ZenohOptions.agent(listen=[endpoint]), "mirrax_test")
    agent = Agent(desc, sim.robot, clock, wire=wire)
    agent.start()
    client = Bus.open(ZenohOptions.tool(connect=[endpoint]), "mirrax_test")
    recorder = Recorder(client)
    recorder.wait("status", lambda s: True, timeout=30.0)
    recorder.wait("odom", lambda o: True, timeout=30.0)  # status comes first on connect; a test may start from odom
    yield agent, client, recorder
    client.close()
    agent.stop()
    wire.close()


def send_for(client: Bus, topic: str, msg, seconds: float, rate_hz: float = 20.0) -> None:
    for _ in range(round(seconds * rate_hz)):
        client.publish(topic, msg)
        time.sleep(1.0 / rate_hz)


def test_telemetry_arrives_at_its_rates(running, desc):
    agent, _client, rec = running
    time.sleep(0.5)
    t0 = time.monotonic()
    time.sleep(3.0)
    t1 = time.monotonic()
    for topic in TELEMETRY:
        rate = rec.count_between(topic, t0, t1) / (t1 - t0)
        nominal = nominal_rate_hz(topic, desc)
        assert rate == pytest.approx(nominal, rel=0.15), f"{topic}: {rate:.1f} Hz against {nominal} Hz"
    hz, _ = agent.loop_figures()
    assert hz == pytest.approx(agent.rate_hz, rel=0.05)


def test_robot_description_is_latched(running, desc):
    _agent, client, _rec = running
    urdf = client.get_latched("robot_description", timeout=5.0)
    root = ET.fromstring(urdf.data)
    assert {j.get("name") for j in root.findall("joint")} >= {"leg_1", "leg_2", "wheel_1", "pan", "tilt", "arm_lift"}


def test_the_agent_latches_the_description_and_fixed_joints_as_messages(running, desc):
    """A viewer that subscribes gets robot_description and tf_static as messages; get answers too."""
    _agent, client, _rec = running
    got: dict[str, object] = {}
    for topic in ("robot_description", "tf_static"):
        client.subscribe(topic, lambda msg, _raw, topic=topic: got.setdefault(topic, msg))
    assert until(lambda: len(got) == 2, 5.0), sorted(got)
    assert got["robot_description"].data == build_urdf(desc)
    fixed = [(t.parent, t.child) for t in fixed_transforms(joint_tree(desc))]
    assert [(t.header.frame_id, t.child_frame_id) for t in got["tf_static"].transforms] == fixed
    latched = client.get_latched("tf_static", timeout=5.0)
    assert [(t.header.frame_id, t.child_frame_id) for t in latched.transforms] == fixed


def test_twist_moves_odom_forward_at_speed(running):
    _agent, client, rec = running
    x0 = m.odometry_to_pose2d(rec.last("odom"))
    started = time.monotonic()
    send_for(client, "cmd_vel", m.twist(0.25, 0.0, 0.0), 2.0)
    sent_s = time.monotonic() - started  # 2 s, or longer when a loaded machine slows the sender
    odom = rec.last("odom")
    vx, vy, _ = m.odometry_to_twist(odom)
    assert vx == pytest.approx(0.25, rel=0.05) and abs(vy) < 0.01
    assert until(lambda: abs(m.odometry_to_twist(rec.last("odom"))[0]) < 0.01, 10.0), "the watchdog stops it"
    x1 = m.odometry_to_pose2d(rec.last("odom"))
    # the sending time at 0.25 m/s, plus up to the watchdog's 0.3 s and a tick; forward is +x at theta = 0
    assert 0.25 * 2.0 * 0.9 < x1[0] - x0[0] < 0.25 * (sent_s + 0.4)
    assert abs(x1[1] - x0[1]) < 0.01


def test_leg_command_while_driving_is_refused_with_reason_then_applied(running):
    _agent, client, rec = running
    target = (70 * math.pi / 180, -70 * math.pi / 180)
    stop = threading.Event()

    def joystick():
        while not stop.is_set():
            client.publish("cmd_vel", m.twist(0.2, 0.0, 0.0))
            time.sleep(0.05)

    t = threading.Thread(target=joystick)
    t.start()
    try:
        time.sleep(0.5)
        client.publish("cmd_legs", m.joint_state(["leg_1", "leg_2"], target))
        refused = rec.wait("status", lambda s: s.last_command == "cmd_legs")
    finally:
        stop.set()
        t.join()
    assert refused.last_outcome.startswith("refused:") and "move" in refused.last_outcome
    # stopped: the watchdog zeroes the twist, the wheels settle, the dwell passes
    rec.wait("status", lambda s: s.mode == "idle", timeout=5.0)
    seq = rec.last("status").outcome_seq
    client.publish("cmd_legs", m.joint_state(["leg_1", "leg_2"], target))
    ok = rec.wait("status", lambda s: s.outcome_seq > seq and s.last_command == "cmd_legs")
    assert ok.last_outcome == "accepted"
    js = rec.wait("joint_states", lambda j: abs(m.joint_positions(j)["leg_1"] - target[0]) < 0.01, timeout=5.0)
    assert m.joint_positions(js)["leg_2"] == pytest.approx(target[1], abs=0.01)


def test_malformed_payload_is_answered_and_survived(running):
    agent, client, rec = running
    key = client.key("cmd_legs")
    client.session.put(key, b"\x00\x01\x00\x00garbage")
    bad = rec.wait("status", lambda s: s.last_command == "cmd_legs" and "malformed" in s.last_outcome)
    assert bad.last_outcome.startswith("refused: malformed payload")
    n = len(rec.msgs["odom"])
    assert until(lambda: len(rec.msgs["odom"]) > n + 15, 10.0), "odom stopped after a malformed payload"
    assert agent._thread.is_alive()


def test_front_lidar_sees_the_wall_at_its_true_range(running, desc):
    _agent, _client, rec = running
    scan = rec.wait("scan_front", lambda s: True)
    angles = m.laser_scan_angles(scan)
    ranges = np.asarray(scan.ranges)
    ahead = np.argsort(np.abs(angles))[:3]  # the beams nearest straight ahead
    # at the start pose the front LiDAR sits at x = start + l1, looking along +x at the wall face x = 0
    start_x = -1.75
    expected = (0.0 - (start_x + desc.geometry.l1)) / np.cos(angles[ahead])
    noise = desc.sensors.lidar_front.noise_m
    finite = np.isfinite(ranges[ahead])
    assert finite.sum() >= 2
    np.testing.assert_allclose(ranges[ahead][finite], expected[finite], atol=4 * noise)


def test_status_reports_geometry_and_servos(running, desc):
    _agent, _client, rec = running
    s = rec.wait("status", lambda s: len(s.servos) == 8)
    assert s.mode in ("idle", "settling")
    assert s.gsi == pytest.approx(0.2357, abs=1e-3)
    assert s.footprint_width_m == pytest.approx(0.4865, abs=1e-3)
    assert s.battery_v == pytest.approx(desc.battery.nominal_v, abs=0.5)
    assert s.pose_source == "scan_matching"  # the simulator's default too: no ground truth unless asked
    s = rec.wait("status", lambda s: s.localization == "tracking")  # the front scans match its own map
    assert s.match_fitness > 0.8 and s.match_rmse_m < 0.03 and s.pose_std_m < 0.05, s  # the map starts here
    assert {sv.name for sv in s.servos} == {"wheel_1", "wheel_2", "wheel_3", "wheel_4", "leg_1", "leg_2", "pan", "tilt"}


def test_estop_over_zenoh(running):
    _agent, client, rec = running
    client.publish("estop", m.bool_msg(True))
    s = rec.wait("status", lambda s: s.estop)
    assert s.mode == "estop"
    client.publish("cmd_vel", m.twist(0.3, 0, 0))
    s = rec.wait("status", lambda s: s.last_command == "cmd_vel" and s.last_outcome.startswith("refused"))
    assert "e-stop" in s.last_outcome
    client.publish("estop", m.bool_msg(False))
    rec.wait("status", lambda s: not s.estop)
