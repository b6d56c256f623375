"""Test fixture: a simulated mission recorded straight to MCAP, faster than real time (tests, benchmarks).

The agent runs in lockstep on a simulated clock; what it publishes is encoded and written as the
recorder would have received it over Zenoh (log time = the message's stamp). The mission is the
deployment's pattern: stop, sweep the pan unit, drive on, sweep again.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from groundstation.recording.writer import MissionMetadata, MissionRecorder
from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.description import DEFAULT_DESCRIPTION, RobotDescription
from robot_agent.sim.world import load_world
from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

OnMessage = Callable[[str, Any], None]


class CaptureWire:
    """Stands in for the agent's Zenoh bus: every publish is recorded (and handed to a callback)."""

    def __init__(self, recorder: MissionRecorder | None, on_message: OnMessage | None = None) -> None:
        self.recorder = recorder
        self.on_message = on_message
        self.published = 0
        self.latest_ns: int | None = None  # the newest stamp published

    def publish(self, topic: str, msg: Any) -> None:
        self.published += 1
        if self.recorder is not None:
            # One clock in the file, as a live recording's arrival times: a message without a
            # header (tf) is logged at the newest stamp, not at the writer's wall clock.
            if hasattr(msg, "header"):
                self.latest_ns = int(m.header_stamp_s(msg) * 1e9)
            self.recorder.write(topic, m.encode(msg), self.latest_ns)
        if self.on_message is not None:
            self.on_message(topic, msg)


def run_survey(agent: Agent, seconds: float, sweep_rate: float = 0.6) -> None:
    """Sweep, drive 1 m forward at 0.25 m/s, sweep again, and repeat until ``seconds`` pass."""
    end = agent.clock.now() + seconds
    forward = True
    while agent.clock.now() < end:
        agent.run_for(0.6)  # stand still for the dwell
        agent.submit("cmd_scan", m.scan_command(-math.pi / 2, math.pi / 2, sweep_rate))
        agent.run_for(min(2 * math.pi / sweep_rate + 0.5, max(end - agent.clock.now(), 0.0)))
        for _ in range(int(4.0 / 0.05)):
            if agent.clock.now() >= end:
                break
            agent.submit("cmd_vel", m.twist(0.25 if forward else -0.25, 0.0, 0.0))
            agent.run_for(0.05)
        forward = not forward


def record_simulated_mission(desc: RobotDescription, path: Path, seconds: float, *,
                             on_message: OnMessage | None = None, seed: int = 0,
                             start_time: float = 1_800_000_000.0) -> tuple[MissionRecorder, Agent]:
    """Record ``seconds`` of a simulated survey to ``path``; returns the closed recorder and agent."""
    from robot_agent.model.urdf import build_urdf

    meta = MissionMetadata("MIRRAX", operator="simulation", site="cell", robot_description=build_urdf(desc),
                           description_toml=DEFAULT_DESCRIPTION.read_text())
    clock = SimClock(start=start_time)
    recorder = MissionRecorder(path, meta, clock_ns=lambda: round(clock.now() * 1e9))
    sim = SimulatedMirrax(desc, load_world(None, desc), clock.now, seed=seed)
    agent = Agent(desc, sim.robot, clock, wire=CaptureWire(recorder, on_message))  # type: ignore[arg-type]
    try:
        run_survey(agent, seconds)
    finally:
        recorder.close()
    return recorder, agent


@contextlib.contextmanager
def agent_on_loopback(desc: RobotDescription, namespace: str, endpoint: str | None = None
                      ) -> Iterator[tuple[Agent, Bus, str]]:
    """A simulated agent publishing in real time on ``endpoint`` (default a free loopback port),
    for as long as the block runs: (the agent, its own bus, the endpoint to connect to)."""
    endpoint = endpoint or f"tcp/127.0.0.1:{free_tcp_port()}"
    clock = SimClock(start=time.time(), time_scale=1.0)
    sim = SimulatedMirrax(desc, load_world(None, desc), clock.now)
    wire = Bus.open(ZenohOptions.agent(listen=[endpoint]), namespace)
    agent = Agent(desc, sim.robot, clock, wire=wire)
    agent.start()
    try:
        yield agent, wire, endpoint
    finally:
        agent.stop()
        wire.close()
