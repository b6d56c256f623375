"""A flood of bad commands from another process must not delay the e-stop or starve telemetry.

Real processes and real Zenoh on loopback: ``mirrax agent --sim`` in one process,
tests/flood_client.py in another (100k payloads as fast as it can send, an e-stop in the middle),
and this process watching odom and status. The bounds here are generous (a loaded 2-core CI
machine); bench/bench_estop_flood.py prints the figures against the 100 ms goals.
"""

from __future__ import annotations

import time

import pytest
from flood_client import simulated_robot

from robot_agent.agent.loop import IMMEDIATE_STATUS_PER_S
from robot_agent.wire import messages as m
from robot_agent.wire.keys import TOPICS

pytestmark = pytest.mark.timeout(240)
# Far above the 100 ms goal (the bench measures that), far below what an unbounded queue gives
# (seconds): a busy machine passes, the old intake does not.
LATENCY_BOUND_S = 0.5
ODOM_GAP_BOUND_S = 0.5


@pytest.fixture
def robot(tmp_path):
    log_path = tmp_path / "agent.log"
    with simulated_robot(log_path) as robot:
        yield robot
        assert robot.agent.poll() is None, "the agent died"
    text = log_path.read_text()
    assert "Traceback" not in text, text[-2000:]


@pytest.mark.parametrize(
    ("topic", "payload", "count"),
    [("cmd_vel", "garbage", 100_000), ("cmd_vel", "absurd", 100_000), ("cmd_legs", "legs", 20_000)],
)
def test_estop_latches_and_odom_flows_during_a_flood(robot, topic, payload, count):
    watcher = robot.watcher
    assert not watcher.status.estop
    report = robot.flood(topic, payload, count)
    watcher.wait(lambda w: w.estop_seen is not None, 30, "status.estop true")
    latency = watcher.estop_seen - report["estop_at"]
    settle = max(time.monotonic(), report["flood_end"] + 1.0)
    watcher.wait(lambda w: time.monotonic() > settle, 5, "the end of the flood")
    gap = watcher.largest_odom_gap(report["flood_start"], report["flood_end"] + 0.5)
    window = settle - report["flood_start"]
    statuses = watcher.statuses_between(report["flood_start"], settle)
    print(f"{topic}/{payload}: {report['sent']} in {report['flood_end'] - report['flood_start']:.2f} s, "
          f"e-stop latency {latency * 1e3:.1f} ms, largest odom gap {gap * 1e3:.1f} ms, "
          f"{statuses} statuses in {window:.2f} s")
    assert 0 < latency < LATENCY_BOUND_S
    assert gap < ODOM_GAP_BOUND_S
    assert watcher.status.estop and watcher.status.mode == "estop"
    # the refusals reached the operator clipped, counted and rate-limited, not echoed whole
    assert len(watcher.status.last_outcome) < 400
    periodic, immediate = TOPICS["status"].rate_hz, IMMEDIATE_STATUS_PER_S
    assert statuses <= (periodic + immediate) * (window + 1) + 2


def test_a_garbage_estop_payload_latches_over_zenoh(robot):
    bus, watcher = robot.bus, robot.watcher
    assert bus.wait_matched("estop", 10.0)
    bus.session.put(bus.key("estop"), b"\xde\xad")
    watcher.wait(lambda w: w.estop_seen is not None, 10, "status.estop true")
    assert any("unreadable estop payload" in f for f in watcher.status.faults)
    bus.publish("estop", m.bool_msg(False))
    watcher.wait(lambda w: not w.status.estop, 10, "the explicit release")
