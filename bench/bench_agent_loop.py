"""Agent loop period jitter at 100 Hz with both LiDARs, the detector and Zenoh publishing.

Runs the real agent loop (simulated robot, clock at real speed) publishing every topic on a
loopback Zenoh session with a subscriber attached, and measures the wall-clock period between
tick starts and the tick's own duration. Prints p50 / p99 / max of both.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.description import load_description
from robot_agent.sim.world import load_world
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

SECONDS = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0


def main() -> None:
    desc = load_description()
    clock = SimClock(start=0.0, time_scale=1.0)
    sim = SimulatedMirrax(desc, load_world(None, desc), clock.now)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    wire = Bus.open(ZenohOptions.agent(listen=[endpoint]), "bench")
    client = Bus.open(ZenohOptions.tool(connect=[endpoint]), "bench")
    received = {"n": 0}
    for topic in ("odom", "joint_states", "tf", "scan_front", "scan_top", "gamma", "status"):
        client.subscribe(topic, lambda _m, _r: received.__setitem__("n", received["n"] + 1))
    agent = Agent(desc, sim.robot, clock, wire=wire)
    starts: list[float] = []
    durations: list[float] = []
    tick = agent.tick

    def timed_tick(now: float) -> None:
        t = time.perf_counter()
        starts.append(t)
        tick(now)
        durations.append(time.perf_counter() - t)

    agent.tick = timed_tick  # type: ignore[method-assign]
    agent.start()
    time.sleep(SECONDS)
    agent.stop()
    client.close()
    wire.close()
    period = np.diff(starts[10:]) * 1e3
    dur = np.array(durations[10:]) * 1e3
    target = 1e3 / agent.rate_hz
    # lateness of each tick start against the fixed 100 Hz schedule (the loop does not drift)
    k = np.round((np.array(starts[10:]) - starts[10]) / (target / 1e3))
    late = (np.array(starts[10:]) - starts[10] - k * target / 1e3) * 1e3
    late -= np.percentile(late, 1)  # the schedule's phase is unknown: take the earliest starts as on time
    print(f"agent loop at {agent.rate_hz:.0f} Hz for {SECONDS:.0f} s, both LiDARs + gamma + Zenoh "
          f"({received['n']} messages received)")
    print(f"  ticks {len(starts)}  achieved {(len(starts) - 11) / (starts[-1] - starts[10]):.2f} Hz")
    print(f"  period     p50 {np.percentile(period, 50):.3f} ms  p99 {np.percentile(period, 99):.3f} ms  "
          f"max {period.max():.3f} ms")
    print(f"  start lateness vs schedule  p50 {np.percentile(late, 50):.3f} ms  p99 {np.percentile(late, 99):.3f} ms")
    print(f"  tick work  p50 {np.percentile(dur, 50):.3f} ms  p99 {np.percentile(dur, 99):.3f} ms  "
          f"mean {statistics.fmean(dur):.3f} ms ({100 * statistics.fmean(dur) / target:.0f}% of the period)")


if __name__ == "__main__":
    main()
