"""Time one full servo cycle -- read all (one sync read of the state block of all servos) plus
write all (sync write of wheel Goal Velocity and of leg/pan/tilt Goal Position) -- through the
real driver (DynamixelBus on dynamixel-sdk) against the bus emulator on a pty. Plain script.

    .venv/bin/python bench/bench_servo_cycle.py [cycles] [--inprocess]

By default the emulator runs as its own process (``mirrax servo-emulator``), as it would beside
the agent; ``--inprocess`` runs it as a thread here instead (then the two share one GIL).

A pty has no wire: bytes cross it as fast as the processes run. So this also prints the time the
same bytes would take on a real 8N1 line at the description's baud rate, from the byte counts the
driver saw. That wire time, not the pty time, is the floor on real hardware, before the USB
adapter's latency (an FTDI U2D2 adds up to its latency timer per turnaround; set it to 1 ms).
"""

from __future__ import annotations

import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from robot_agent.description import load_description  # noqa: E402
from robot_agent.servos.dynamixel import BusEmulator, DynamixelBus  # noqa: E402
from robot_agent.servos.dynamixel.protocol import wire_time_s  # noqa: E402

WARMUP = 200


def percentile(sorted_values: list[float], q: float) -> float:
    k = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return sorted_values[k]


def main(argv: list[str]) -> int:
    inprocess = "--inprocess" in argv
    args = [a for a in argv if not a.startswith("--")]
    cycles = int(args[0]) if args else 2000
    desc = load_description()
    baud = desc.servos.baud
    period_s = 1.0 / desc.control.rate_hz
    n_servos = len(desc.servos.joints)

    with tempfile.TemporaryDirectory(prefix="mirrax-bench-") as tmp:
        link = Path(tmp) / "servos"
        emu = proc = None
        if inprocess:
            emu = BusEmulator(desc, link=link).start()
        else:
            proc = subprocess.Popen(
                [sys.executable, "-m", "mirrax.commands.servo_emulator", "--link", str(link)],
                cwd=REPO, stdout=subprocess.PIPE, text=True,
            )
            assert proc.stdout is not None
            proc.stdout.readline()  # "serving ..." once the link exists
        try:
            bus = DynamixelBus(desc, str(link), strict=True)
            bus.set_torque(True)
            goals = {j.name: 0.0 for j in desc.servos.joints}

            def cycle(k: int) -> None:
                states = bus.read_all()
                assert all(s.fresh for s in states.values())
                for name in goals:  # something that changes, within every limit
                    goals[name] = 0.05 * math.sin(k / 50.0)
                bus.write_goals(goals)

            for k in range(WARMUP):
                cycle(k)
            tx0, rx0 = bus.byte_counts
            samples = []
            for k in range(cycles):
                t0 = time.perf_counter()
                cycle(k)
                samples.append(time.perf_counter() - t0)
            tx1, rx1 = bus.byte_counts
            health = bus.health()
            bus.close()
        finally:
            if emu is not None:
                emu.stop()
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=5)

    samples.sort()
    med, p99, worst = statistics.median(samples), percentile(samples, 0.99), samples[-1]
    tx, rx = (tx1 - tx0) / cycles, (rx1 - rx0) / cycles
    wire = wire_time_s(round(tx + rx), baud)
    where = "an in-process thread" if inprocess else "a separate process"
    print(f"servo cycle: read all + write all, {n_servos} servos, {cycles} cycles, emulator as {where}, over a pty")
    print(f"  pty time   median {med * 1e3:.3f} ms   p99 {p99 * 1e3:.3f} ms   max {worst * 1e3:.3f} ms")
    print(f"  of the {period_s * 1e3:g} ms control period ({desc.control.rate_hz:g} Hz): "
          f"median {med / period_s:.1%}, p99 {p99 / period_s:.1%}")
    print(f"  bytes per cycle: {tx:.0f} sent + {rx:.0f} received = {tx + rx:.0f} "
          f"(3 packets out, {n_servos} status packets back)")
    print(f"  wire time at {baud} baud (8N1, return delay 0): {wire * 1e3:.3f} ms "
          f"= {wire / period_s:.1%} of the period")
    c = health.counters
    print(f"  retries {c['retries']}, CRC errors {c['crc_errors']}, timeouts {c['timeouts']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
