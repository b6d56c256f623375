"""The servos' own Bus Watchdog stops the robot when the agent process dies: real processes.

``mirrax servo-emulator`` serves the servos on a pty; ``mirrax agent --sim --servos dynamixel:``
drives them through the real driver; this test drives the agent over Zenoh, SIGKILLs it mid-run
and, from a third party on the same pty (the vendor SDK), finds every wheel stopped by the servos
themselves. Kill-to-trip comes from the emulator's stderr (time.monotonic is CLOCK_MONOTONIC, the
same clock in every process on Linux).
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from robot_agent.servos.dynamixel import TimedPortHandler, WatchdogTrip, control_table_for
from robot_agent.servos.dynamixel.units import to_signed
from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parent.parent
WHEEL_IDS = (1, 2, 3, 4)
SPEED = 0.2  # m/s, the held joystick
CMD_RATE_HZ = 20.0
READ_AT_S = 1.0  # after the kill: well past the 0.3 s watchdog and the wheels' spin-down
STARTUP_S = 60.0  # generous: two interpreters starting on a loaded machine
PATIENT_MS = 1000.0  # status timeout of our reads: a loaded machine may answer far later than 34 ms
READ_LAG_S = 0.05  # how late the emulator may read the agent's last packet on a loaded machine


class Lines:
    """Lines of a child's pipe as they arrive, read in a thread (so the pipe never fills)."""

    def __init__(self, stream: IO[str]) -> None:
        self.lock = threading.Lock()
        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            with self.lock:
                self.lines.append(line.rstrip("\n"))

    def snapshot(self) -> list[str]:
        with self.lock:
            return list(self.lines)


def wait_for(pred: Callable[[], object], timeout: float, what: str, step: float = 0.01) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(step)
    if not pred():
        raise AssertionError(f"{what}: not within {timeout:g} s")


def mirrax(*args: str, **kwargs) -> subprocess.Popen:  # noqa: ANN003
    return subprocess.Popen([sys.executable, "-m", "mirrax.cli", *args], cwd=REPO, text=True, **kwargs)


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[tuple[Path, subprocess.Popen, Lines, Lines]]:
    link = tmp_path / "tty"
    proc = mirrax("servo-emulator", "--link", str(link), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out, err = Lines(proc.stdout), Lines(proc.stderr)
    try:
        wait_for(lambda: link.is_symlink() or proc.poll() is not None, STARTUP_S, "the emulator's link")
        assert proc.poll() is None, f"servo-emulator exited: {err.snapshot()}"
        yield link, proc, out, err
    finally:
        stop(proc)


def test_sigkilled_agent_is_stopped_by_the_servos_bus_watchdog(desc, tmp_path: Path, emulator) -> None:  # noqa: ANN001
    link, emu_proc, emu_out, emu_err = emulator
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"watchdog_{os.getpid()}_{secrets.token_hex(4)}"
    agent_log = tmp_path / "agent.log"
    publishing = threading.Event()
    with agent_log.open("w") as log:
        agent = mirrax("agent", "--sim", "--servos", f"dynamixel:{link}", "--listen", endpoint, "--ns", ns,
                       stdout=log, stderr=subprocess.STDOUT)
    client = publisher = port = None
    try:
        client = Bus.open(ZenohOptions.tool(connect=[endpoint]), ns, wait_s=STARTUP_S)  # it starts meanwhile
        latest: dict[str, object] = {}
        client.subscribe("status", lambda msg, _raw: latest.__setitem__("status", msg))
        client.subscribe("odom", lambda msg, _raw: latest.__setitem__("odom", msg))
        wait_for(lambda: "status" in latest or agent.poll() is not None, STARTUP_S, "the agent's status")
        assert agent.poll() is None, agent_log.read_text()

        def hold_the_joystick() -> None:
            while publishing.is_set():
                client.publish("cmd_vel", m.twist(SPEED, 0.0, 0.0))
                time.sleep(1.0 / CMD_RATE_HZ)

        publishing.set()
        publisher = threading.Thread(target=hold_the_joystick, daemon=True)
        publisher.start()

        def at_speed() -> bool:
            odom = latest.get("odom")
            return odom is not None and abs(m.odometry_to_twist(odom)[0] - SPEED) < 0.03 * SPEED

        wait_for(at_speed, 30.0, f"odom at {SPEED} m/s")
        trips_before = len([ln for ln in emu_err.snapshot() if WatchdogTrip.parse(ln)])

        t_kill = time.monotonic()
        agent.send_signal(signal.SIGKILL)
        publishing.clear()
        agent.wait(timeout=10)

        # the servos stop by themselves: one stderr line per servo (nobody talks to them meanwhile)
        def trips() -> dict[int, WatchdogTrip]:
            found = [t for ln in emu_err.snapshot() if (t := WatchdogTrip.parse(ln))][trips_before:]
            return {t.id: t for t in found}

        wait_for(lambda: len(trips()) == len(desc.servos.joints), 10.0, "a bus watchdog trip of every servo")
        kill_to_trip = {i: t.t - t_kill for i, t in trips().items()}
        armed_s = desc.control.watchdog_s
        for i, dt in kill_to_trip.items():
            # at most the armed time after the kill (the last packet came before it), plus the
            # emulator's lag in reading that packet; and not before the kill
            assert 0.0 < dt <= armed_s + READ_LAG_S, f"servo {i}: tripped {dt:+.3f} s from the kill"
        for i in WHEEL_IDS:
            assert trips()[i].stop == "goal velocity 0"

        # a third party on the bus, only now (its packets would feed the watchdogs); the SDK's
        # port with a patient status timeout (the driver's), so a loaded machine is not silence
        time.sleep(max(0.0, t_kill + READ_AT_S - time.monotonic()))
        port = TimedPortHandler(str(link), PATIENT_MS)
        assert port.setBaudRate(desc.servos.baud)
        ph = PacketHandler(desc.servos.protocol)
        ct = control_table_for(desc.servos)
        t_read = time.monotonic()
        for i in WHEEL_IDS:
            velocity, result, error = ph.read4ByteTxRx(port, i, ct["present_velocity"].address)
            assert (result, error) == (COMM_SUCCESS, 0)
            assert to_signed(velocity, 4) == 0, f"wheel servo {i} still turning at {t_read - t_kill:.2f} s"
            watchdog, result, _ = ph.read1ByteTxRx(port, i, ct["bus_watchdog"].address)
            assert result == COMM_SUCCESS and to_signed(watchdog, 1) == -1
            torque, result, _ = ph.read1ByteTxRx(port, i, ct["torque_enable"].address)
            assert result == COMM_SUCCESS and torque == 1  # stopped and holding, not let go
        print(
            f"\nkill to trip: {min(kill_to_trip.values()) * 1000:.1f} .. {max(kill_to_trip.values()) * 1000:.1f} ms "
            f"(watchdog {armed_s * 1000:.0f} ms); wheels read at rest {t_read - t_kill:.2f} s after the kill"
        )
    finally:
        publishing.clear()
        if publisher is not None:
            publisher.join(timeout=5)
        if port is not None:
            port.closePort()
        if client is not None:
            client.close()
        stop(agent, signal.SIGKILL)
    stop(emu_proc)
    assert emu_proc.returncode == 0
    emu_out.thread.join(timeout=5)
    assert "bus watchdog trips" in emu_out.snapshot()[-1]
