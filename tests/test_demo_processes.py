"""`mirrax demo` runs the agent in a process of its own: real processes and signals.

- SIGTERM (or Ctrl-C) to the demo stops both, exit 0.
- SIGKILL to the demo, which cannot clean up: the kernel stops the agent (parent-death signal),
  so no robot is left running without its station.
- The agent dying: the demo says so and exits non-zero.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from waiting import until

from robot_agent.wire.session import Bus, SessionError, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parents[1]


def children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended


class Demo:
    def __init__(self, tmp_path: Path) -> None:
        self.zenoh_port = free_tcp_port()
        self.stderr = tmp_path / "demo.stderr"
        cmd = [sys.executable, "-m", "mirrax.cli", "demo", "--port", "0", "--zenoh-port", str(self.zenoh_port),
               "--no-record", "--no-gamepad"]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=self.stderr.open("w"), text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("MIRRAX demo: open http://127.0.0.1:"), (line, self.stderr.read_text()[-2000:])
        agents = children(self.proc.pid)  # started before the URL line: the station waits for it
        assert len(agents) == 1, agents
        self.agent_pid = agents[0]
        cmdline = Path(f"/proc/{self.agent_pid}/cmdline").read_bytes().split(b"\0")
        assert b"agent" in cmdline and b"--sim" in cmdline, cmdline

    def robot_answers(self) -> bool:
        try:  # a client cannot open where nobody listens
            bus = Bus.open(ZenohOptions.tool(connect=[f"tcp/127.0.0.1:{self.zenoh_port}"]), "mirrax")
        except SessionError:
            return False
        try:
            return bus.get_latched("robot_description", timeout=2.0) is not None
        finally:
            bus.close()

    def close(self) -> None:
        for pid in (self.proc.pid, self.agent_pid):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        self.proc.wait(30)


@pytest.fixture
def demo(tmp_path):
    d = Demo(tmp_path)
    yield d
    d.close()


def test_sigterm_stops_the_demo_and_its_agent(demo):
    assert demo.robot_answers()
    demo.proc.send_signal(signal.SIGTERM)
    assert demo.proc.wait(60) == 0
    assert until(lambda: not alive(demo.agent_pid), 30.0), "the agent outlived the demo"


def test_a_killed_demo_takes_its_agent_with_it(demo):
    assert demo.robot_answers()
    os.kill(demo.proc.pid, signal.SIGKILL)
    demo.proc.wait(30)
    assert until(lambda: not alive(demo.agent_pid), 30.0), "the orphaned agent is still running"
    assert not demo.robot_answers()


def test_the_demo_stops_and_says_so_when_its_agent_dies(demo):
    os.kill(demo.agent_pid, signal.SIGKILL)
    assert demo.proc.wait(60) == 1
    assert "the simulated agent exited with code -9; stopping" in demo.stderr.read_text()
