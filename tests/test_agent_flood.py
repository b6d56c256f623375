"""A flood of bad commands from another process must not delay the e-stop or starve telemetry.

Real processes and real Zenoh on loopback: ``mirrax agent --sim`` in one process,
tests/flood_client.py in another (100k payloads as fast as it can send, an e-stop in the middle),
and this process watching odom and status. The bounds here are generous (a loaded 2-core CI
machine); bench/bench_estop_flood.py prints the figures against the 100 ms goals.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest

from robot_agent.agent.loop import IMMEDIATE_STATUS_PER_S
from robot_agent.wire import messages as m
from robot_agent.wire.keys import TOPICS
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.timeout(240)
ROOT = Path(__file__).resolve().parents[1]
FLOODER = ROOT / "tests" / "flood_client.py"
# Far above the 100 ms goal (the bench measures that), far below what an unbounded queue gives
# (seconds): a busy machine passes, the old intake does not.
LATENCY_BOUND_S = 0.5
ODOM_GAP_BOUND_S = 0.5


class Watcher:
    """odom arrival times and the first status with the e-stop latched (this process's clock)."""

    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.odom: list[float] = []
        self.statuses: list[float] = []
        self.estop_seen: float | None = None
        self.status = None
        bus.subscribe("odom", lambda _msg, _raw: self._odom())
        bus.subscribe("status", lambda msg, _raw: self._status(msg))

    def _odom(self) -> None:
        with self.lock:
            self.odom.append(time.monotonic())

    def _status(self, msg) -> None:
        with self.lock:
            self.status = msg
            self.statuses.append(time.monotonic())
            if msg.estop and self.estop_seen is None:
                self.estop_seen = time.monotonic()

    def largest_odom_gap(self, t0: float, t1: float) -> float:
        with self.lock:
            times = [t for t in self.odom if t0 <= t <= t1]
        return max((b - a for a, b in zip(times, times[1:])), default=float("inf"))

    def statuses_between(self, t0: float, t1: float) -> int:
        with self.lock:
            return sum(t0 <= t <= t1 for t in self.statuses)

    def wait(self, pred, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if pred(self):
                    return
            time.sleep(0.01)
        raise AssertionError(f"{what} not seen within {timeout} s")


@dataclass
class Robot:
    endpoint: str
    ns: str
    agent: subprocess.Popen
    bus: Bus
    watcher: Watcher


@pytest.fixture
def robot(tmp_path):
    """``mirrax agent --sim`` in its own process, and this process's Zenoh client watching it.
    Its log goes to a file (a pipe nobody reads would block its writes)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"flood{uuid.uuid4().hex[:8]}"
    log_path = tmp_path / "agent.log"
    with log_path.open("w") as log:
        agent = subprocess.Popen(
            [sys.executable, "-m", "robot_agent.cli", "agent", "--sim", "--listen", endpoint, "--ns", ns],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log,
        )
    bus = Bus.open(ZenohOptions.tool(connect=[endpoint]), ns)
    try:
        watcher = Watcher(bus)
        watcher.wait(lambda w: w.status is not None and len(w.odom) > 20, 60, "the agent's status and odom")
        yield Robot(endpoint, ns, agent, bus, watcher)
        assert agent.poll() is None, "the agent died"
    finally:
        bus.close()
        agent.terminate()
        try:
            agent.wait(10)
        except subprocess.TimeoutExpired:
            agent.kill()
            agent.wait(10)
    text = log_path.read_text()
    assert "Traceback" not in text, text[-2000:]


@pytest.mark.parametrize(
    ("topic", "payload", "count"),
    [("cmd_vel", "garbage", 100_000), ("cmd_vel", "absurd", 100_000), ("cmd_legs", "legs", 20_000)],
)
def test_estop_latches_and_odom_flows_during_a_flood(robot, topic, payload, count):
    watcher = robot.watcher
    assert not watcher.status.estop
    flood = subprocess.run(
        [sys.executable, str(FLOODER), "--connect", robot.endpoint, "--ns", robot.ns, "--topic", topic,
         "--payload", payload, "--count", str(count)],
        capture_output=True, text=True, timeout=180, cwd=ROOT,
    )
    assert flood.returncode == 0, flood.stderr
    report = json.loads(flood.stdout.strip().splitlines()[-1])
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
