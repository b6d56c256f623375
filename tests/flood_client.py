"""A separate process that floods a robot's command key, with one e-stop in the middle.

    python tests/flood_client.py --connect tcp/127.0.0.1:PORT --ns NS --topic cmd_vel \
        --payload garbage --count 100000 [--no-estop]

Payloads: ``garbage`` (random bytes, a fresh one each time), ``absurd`` (a twist of 1e308 m/s),
``legs`` (a cmd_legs target far outside the joint limits). Prints one JSON line when done:
``{"sent": N, "flood_start": t0, "flood_end": t1, "estop_at": t}`` with time.monotonic()
seconds, which on Linux any other process on the machine can compare with its own.
Used by tests/test_agent_flood.py and bench/bench_estop_flood.py.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot_agent.wire import messages as m  # noqa: E402
from robot_agent.wire.messages import encode  # noqa: E402
from robot_agent.wire.session import Bus, ZenohOptions  # noqa: E402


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
        publisher = bus.session.declare_publisher(bus.key(args.topic))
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
