"""Time one 100 Hz control tick: supervisor tick + feedback law + A(x) x_c' (A from the current x)
+ limit scaling, as ``robot_agent.control.step.control_step`` runs it. Plain script, no pytest.

    .venv/bin/python bench/bench_control_tick.py [iterations]

For comparison it also times the reference path (kinematics.actuation_matrix + scale_to_limits).
"""

from __future__ import annotations

import math
import statistics
import sys
import time

import numpy as np

from robot_agent.control import FeedbackController, Supervisor, control_step, feedback_velocity, scale_to_limits
from robot_agent.description import load_description
from robot_agent.model.kinematics import KinematicParams, actuation_matrix

GOAL_US = 100.0
WARMUP = 2000


def percentiles_us(samples_ns: list[int]) -> tuple[float, float, float]:
    ordered = sorted(samples_ns)
    n = len(ordered)

    def at(q: float) -> float:
        return ordered[min(n - 1, math.ceil(q * n) - 1)] / 1000.0

    return statistics.median(ordered) / 1000.0, at(0.90), at(0.99)


def bench_tick(iterations: int) -> list[int]:
    desc = load_description()
    sup = Supervisor.from_description(desc)
    ctrl = FeedbackController.from_description(desc)
    dt = 1.0 / desc.control.rate_hz
    rng = np.random.default_rng(1)
    # Varying states, so nothing is a repeat of the previous tick; lists, as the estimator gives.
    states = rng.uniform([-1, -1, -math.pi, 0.2, -1.4], [1, 1, math.pi, 1.4, -0.2], size=(256, 5)).tolist()
    wheels = rng.uniform(-5, 5, size=(256, 4)).tolist()
    legs = [(0.5, -0.5)] * 256
    arm = (0.3, 0.0, 0.0)
    out_ns: list[int] = []
    now = 0.0
    sup.tick(now, wheels[0], legs[0], arm)
    for n in range(WARMUP + iterations):
        now += dt
        k = n & 255
        # cmd_vel arrives from another path; keep the watchdog fed outside the timed region.
        sup.command_twist(now, 0.6, 0.2, 0.8)
        t0 = time.perf_counter_ns()
        out = sup.tick(now, wheels[k], legs[k], arm)
        cmd = control_step(ctrl, out, states[k])
        t1 = time.perf_counter_ns()
        if n >= WARMUP:
            out_ns.append(t1 - t0)
    assert out.mode == "driving" and np.all(np.abs(cmd.u) <= np.asarray(ctrl.u_lim)), "bench is not driving"
    return out_ns


def bench_reference(iterations: int) -> list[int]:
    desc = load_description()
    kp = KinematicParams.from_description(desc)
    x = np.array([0.3, -0.2, 1.0, 0.5, -0.5])
    x_d = x + 0.05
    xdot_d = np.array([0.6, 0.2, 0.8, 0.0, 0.0])
    out_ns: list[int] = []
    for n in range(WARMUP + iterations):
        t0 = time.perf_counter_ns()
        xdot_c = feedback_velocity(x, x_d, xdot_d, desc.control.kp)
        scale_to_limits(actuation_matrix(kp, x), xdot_c, desc.actuator_limits)
        t1 = time.perf_counter_ns()
        if n >= WARMUP:
            out_ns.append(t1 - t0)
    return out_ns


def main() -> None:
    iterations = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    median, p90, p99 = percentiles_us(bench_tick(iterations))
    print(f"control tick (supervisor + feedback + A(x) + scaling), {iterations} iterations:")
    print(f"  median {median:.1f} us   p90 {p90:.1f} us   p99 {p99:.1f} us   goal < {GOAL_US:.0f} us: "
          f"{'met' if p99 < GOAL_US else 'NOT met'} (p99)")  # fmt: skip
    median, p90, p99 = percentiles_us(bench_reference(iterations))
    print("reference path (kinematics.actuation_matrix + numpy scale_to_limits, no supervisor):")
    print(f"  median {median:.1f} us   p90 {p90:.1f} us   p99 {p99:.1f} us")


if __name__ == "__main__":
    main()
