"""The e-stop under a flood of bad commands: latency to status.estop and the largest odom gap.

    .venv/bin/python bench/bench_estop_flood.py [runs]

Real processes on loopback, as tests/test_agent_flood.py: ``mirrax agent --sim`` in one, the
flood client (tests/flood_client.py) in another sending N payloads as fast as it can with one
e-stop in the middle, and this process watching. Per payload kind and run: the time from the
e-stop's publication to the first status with estop true arriving here, and the largest gap
between odom messages from the flood's start to 0.5 s after its end. Goals (issue 9): latency
under 100 ms, odom gap under 100 ms (odom is 50 Hz: 20 ms is no gap at all).
A baseline measured in the same run: the same with no flood (e-stop alone).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from flood_client import Robot, simulated_robot  # noqa: E402

from robot_agent.wire import messages as m  # noqa: E402

CASES = (("cmd_vel", "garbage", 100_000), ("cmd_vel", "absurd", 100_000), ("cmd_legs", "legs", 20_000))


def one_run(robot: Robot, topic: str, payload: str, count: int) -> tuple[float, float, float]:
    """(e-stop latency s, largest odom gap s, flood seconds); releases the stop afterwards."""
    w = robot.watcher
    with w.lock:
        w.estop_seen = None
    if count:
        report = robot.flood(topic, payload, count)
    else:  # the baseline: one e-stop, nothing else
        t0 = time.monotonic()
        robot.bus.publish("estop", m.bool_msg(True))
        report = {"estop_at": t0, "flood_start": t0, "flood_end": t0}
    w.wait(lambda w: w.estop_seen is not None, 30, "status.estop true")
    latency = w.estop_seen - report["estop_at"]
    end = report["flood_end"] + 0.5
    w.wait(lambda _w: time.monotonic() > end, 5, "half a second after the flood")
    gap = w.largest_odom_gap(report["flood_start"], end)
    robot.bus.publish("estop", m.bool_msg(False))
    w.wait(lambda w: w.status is not None and not w.status.estop, 10, "the release")
    return latency, gap, report["flood_end"] - report["flood_start"]


def main() -> int:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    with tempfile.TemporaryDirectory() as tmp, simulated_robot(Path(tmp) / "agent.log") as robot:
        cases = (("estop", "alone", 0), *CASES)
        print(f"e-stop under flood, {runs} runs per case (ms)")
        print(f"{'case':<22} {'sent/s':>10} {'latency p50':>12} {'max':>8} {'odom gap p50':>13} {'max':>8}")
        for topic, payload, count in cases:
            results = [one_run(robot, topic, payload, count) for _ in range(runs)]
            lat = [r[0] * 1e3 for r in results]
            gap = [r[1] * 1e3 for r in results]
            rate = statistics.median(count / r[2] for r in results) if count else 0.0
            print(f"{topic + '/' + payload:<22} {rate:>10,.0f} {statistics.median(lat):>12.1f} {max(lat):>8.1f} "
                  f"{statistics.median(gap):>13.1f} {max(gap):>8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
