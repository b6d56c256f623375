"""How fast the servos' own Bus Watchdog stops the robot when the agent dies, and what the
driver's checks of it cost on the bus. Plain script.

    .venv/bin/python bench/bench_servo_watchdog.py [runs] [--seconds S]

Kill runs: the bus emulator serves the servos on a pty as a thread of this process; each run starts
a real ``mirrax agent --sim --servos dynamixel:PTY`` process, holds a 0.2 m/s joystick over Zenoh
until odom shows the speed, SIGKILLs the agent, and times from the kill to each wheel servo's trip
(the emulator's record of it, the instant its model split at) and to the first instant every
wheel's Present Velocity reads 0, found by polling the emulator's motion model through its test
API every millisecond (which sends no packet, so nothing feeds the watchdogs). The next run's
agent finds the servos expired and clears them at connect.

Byte cost: the driver alone at the control rate for ``--seconds`` (default 10); the bytes of the
cycles that carried a Bus Watchdog check, beyond an ordinary cycle's, per second.
"""

from __future__ import annotations

import secrets
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from robot_agent.description import RobotDescription, load_description  # noqa: E402
from robot_agent.servos.dynamixel import BusEmulator, DynamixelBus  # noqa: E402
from robot_agent.servos.dynamixel.driver import WATCHDOG_CHECK_INTERVAL_S  # noqa: E402
from robot_agent.servos.dynamixel.protocol import wire_time_s  # noqa: E402
from robot_agent.wire import messages as m  # noqa: E402
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port  # noqa: E402

SPEED = 0.2  # m/s
CMD_RATE_HZ = 20.0
POLL_S = 0.001
STARTUP_S = 60.0


def wait_for(pred, timeout: float, what: str, step: float = 0.01) -> None:  # noqa: ANN001
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise RuntimeError(f"{what}: not within {timeout:g} s")
        time.sleep(step)


def kill_run(desc: RobotDescription, emu: BusEmulator) -> tuple[list[float], float]:
    """One run: (kill to trip of each wheel servo, kill to every wheel at Present Velocity 0), s."""
    wheels = [j.id for j in desc.servos.joints if j.mode == 1]
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"bench_watchdog_{secrets.token_hex(4)}"
    agent = subprocess.Popen(
        [sys.executable, "-m", "mirrax.cli", "agent", "--sim", "--servos", f"dynamixel:{emu.path}",
         "--listen", endpoint, "--ns", ns],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    client = Bus.open(ZenohOptions.tool(connect=[endpoint]), ns, wait_s=120.0)  # the agent starts meanwhile
    latest: dict[str, object] = {}
    client.subscribe("odom", lambda msg, _raw: latest.__setitem__("odom", msg))
    publishing = threading.Event()
    publishing.set()

    def hold_the_joystick() -> None:
        while publishing.is_set():
            client.publish("cmd_vel", m.twist(SPEED, 0.0, 0.0))
            time.sleep(1.0 / CMD_RATE_HZ)

    publisher = threading.Thread(target=hold_the_joystick, daemon=True)
    publisher.start()
    try:
        def at_speed() -> bool:
            odom = latest.get("odom")
            return odom is not None and abs(m.odometry_to_twist(odom)[0] - SPEED) < 0.03 * SPEED

        wait_for(at_speed, STARTUP_S, "odom at speed")
        before = len(emu.trips)
        t_kill = time.monotonic()
        agent.send_signal(signal.SIGKILL)
        publishing.clear()
        while any(emu.get(i, "present_velocity") != 0 for i in wheels):
            time.sleep(POLL_S)
        t_zero = time.monotonic()
        agent.wait(timeout=10)
        trips = {t.id: t.t for t in emu.trips[before:]}
        return [trips[i] - t_kill for i in wheels], t_zero - t_kill
    finally:
        publishing.clear()
        publisher.join(timeout=5)
        client.close()
        if agent.poll() is None:
            agent.kill()
            agent.wait()


def check_bytes(desc: RobotDescription, emu: BusEmulator, seconds: float) -> tuple[float, int, int, float]:
    """(extra bytes/s of the watchdog checks, checks, bytes per check, s run) at the control rate."""
    period = 1.0 / desc.control.rate_hz
    goals = {j.name: 0.0 for j in desc.servos.joints}
    with DynamixelBus(desc, emu.path, strict=True) as bus:
        bus.set_torque(True)
        deltas: list[int] = []
        t0 = next_t = time.monotonic()
        while time.monotonic() - t0 < seconds:
            tx, rx = bus.byte_counts
            bus.read_all()
            bus.write_goals(goals)
            tx1, rx1 = bus.byte_counts
            deltas.append(tx1 + rx1 - tx - rx)
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        elapsed = time.monotonic() - t0
    ordinary = Counter(deltas).most_common(1)[0][0]
    extra = [d - ordinary for d in deltas if d != ordinary]
    per_check = round(statistics.median(extra)) if extra else 0
    return sum(extra) / elapsed, len(extra), per_check, elapsed


def main(argv: list[str]) -> int:
    seconds = 10.0
    if "--seconds" in argv:
        k = argv.index("--seconds")
        seconds = float(argv[k + 1])
        argv = argv[:k] + argv[k + 2:]
    runs = int(argv[0]) if argv else 5
    desc = load_description()
    armed_ms = desc.control.watchdog_s * 1000
    with (
        tempfile.TemporaryDirectory(prefix="mirrax-bench-") as tmp,
        BusEmulator(desc, link=Path(tmp) / "servos") as emu,
    ):
        trips: list[float] = []
        zeros: list[float] = []
        for _ in range(runs):
            to_trip, to_zero = kill_run(desc, emu)
            trips += to_trip
            zeros.append(to_zero)
        rate, checks, per_check, elapsed = check_bytes(desc, emu, seconds)

    ms = [1000 * t for t in trips]
    print(f"servo bus watchdog: {runs} runs of SIGKILL to a real agent process driving at {SPEED} m/s "
          f"(watchdog armed at {armed_ms:.0f} ms, emulator in this process)")
    print(f"  kill -> trip, per wheel servo ({len(ms)}):     median {statistics.median(ms):.1f} ms"
          f"   max {max(ms):.1f} ms"
          f"   (min {min(ms):.1f} ms: the agent's last packet came up to a tick before the kill)")
    zs = [1000 * z for z in zeros]
    print(f"  kill -> every wheel at Present Velocity 0: median {statistics.median(zs):.1f} ms   max {max(zs):.1f} ms"
          f"   (from the emulator's motion model, polled every {POLL_S * 1000:g} ms without a packet)")
    wire_ms = 1000 * wire_time_s(round(rate), desc.servos.baud)
    print(f"  watchdog checks while running: {checks} in {elapsed:.1f} s "
          f"(about 1 per {WATCHDOG_CHECK_INTERVAL_S:g} s), {per_check} bytes each: {rate:.0f} extra bytes/s "
          f"= {wire_ms:.2f} ms of wire per s at {desc.servos.baud} baud ({100 * wire_ms / 1000:.3f}% of the bus)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
