"""A separate process that floods a robot's command key, with one e-stop in the middle.

    python tests/flood_client.py --connect tcp/127.0.0.1:PORT --ns NS --topic cmd_vel \
        --payload garbage --count 100000 [--no-estop]

Payloads: ``garbage`` (random bytes, a fresh one each time), ``absurd`` (a twist of 1e308 m/s),
``legs`` (a cmd_legs target far outside the joint limits). Prints one JSON line when done:
``{"sent": N, "flood_start": t0, "flood_end": t1, "estop_at": t}`` with time.monotonic()
seconds, which on Linux any other process on the machine can compare with its own.
:class:`Watcher` is the other side: odom and status as a watching process receives them.
Used by tests/test_agent_flood.py and bench/bench_estop_flood.py.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot_agent.wire import messages as m  # noqa: E402
from robot_agent.wire.messages import encode  # noqa: E402
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port  # noqa: E402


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
    """A simulated agent in its own process and a Zenoh client here watching it."""

    endpoint: str
    ns: str
    agent: subprocess.Popen
    bus: Bus
    watcher: Watcher

    def flood(self, topic: str, payload: str, count: int) -> dict:
        """Run this script against the robot; its JSON report."""
        done = subprocess.run(
            [sys.executable, __file__, "--connect", self.endpoint, "--ns", self.ns, "--topic", topic,
             "--payload", payload, "--count", str(count)],
            capture_output=True, text=True, timeout=180, cwd=ROOT,
        )
        if done.returncode != 0:
            raise RuntimeError(f"flood client failed: {done.stderr.strip()[-500:]}")
        return json.loads(done.stdout.strip().splitlines()[-1])


@contextmanager
def simulated_robot(log_path: Path) -> Iterator[Robot]:
    """``mirrax agent --sim`` on a free loopback port, its log in ``log_path`` (a pipe nobody
    reads would block its writes); stopped on exit, whatever happened."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"flood{uuid.uuid4().hex[:8]}"
    with log_path.open("w") as log:
        agent = subprocess.Popen(
            [sys.executable, "-m", "mirrax.cli", "agent", "--sim", "--listen", endpoint, "--ns", ns],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log,
        )
    bus = Bus.open(ZenohOptions.tool(connect=[endpoint]), ns, wait_s=60.0)  # the agent starts meanwhile
    try:
        watcher = Watcher(bus)
        watcher.wait(lambda w: w.status is not None and len(w.odom) > 20, 60, "the agent's status and odom")
        yield Robot(endpoint, ns, agent, bus, watcher)
    finally:
        bus.close()
        agent.terminate()
        try:
            agent.wait(10)
        except subprocess.TimeoutExpired:
            agent.kill()
            agent.wait(10)


def payloads(kind: str, count: int) -> list[bytes]:
    if kind == "garbage":
        blob = os.urandom(count * 24)
        return [blob[i * 24 : (i + 1) * 24] for i in range(count)]
    if kind == "absurd":
        return [encode(m.twist(1e308, 0.0, 0.0))] * count
    if kind == "legs":
        return [encode(m.joint_state(["leg_1", "leg_2"], [1e9, -1e9]))] * count
    raise SystemExit(f"unknown payload kind {kind!r}: garbage, absurd or legs")


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--ns", required=True)
    p.add_argument("--topic", required=True)
    p.add_argument("--payload", default="garbage")
    p.add_argument("--count", type=int, default=100_000)
    p.add_argument("--no-estop", action="store_true")
    args = p.parse_args()
    data = payloads(args.payload, args.count)
    bus = Bus.open(ZenohOptions.tool(connect=[args.connect]), args.ns)
    try:
        if not (bus.wait_matched(args.topic, 10.0) and bus.wait_matched("estop", 10.0)):
            raise SystemExit("the robot's subscribers were not seen within 10 s")
        # BLOCK, as an operator's commands are sent: every payload reaches the robot, none dropped on the way
        publisher = bus.session.declare_publisher(bus.key(args.topic), congestion_control=zenoh.CongestionControl.BLOCK)
        stop = m.bool_msg(True)
        encode(stop)  # rosbags builds a type's serializer on first use (tens of ms): not in the flood
        middle = args.count // 2
        estop_at = None
        t0 = time.monotonic()
        for i, payload in enumerate(data):
            if i == middle and not args.no_estop:
                estop_at = time.monotonic()
                bus.publish("estop", stop)
            publisher.put(payload)
        t1 = time.monotonic()
        publisher.undeclare()
    finally:
        bus.close()
    print(json.dumps({"sent": len(data), "flood_start": t0, "flood_end": t1, "estop_at": estop_at}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
