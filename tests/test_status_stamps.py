"""Header stamps strictly increase per topic for everything the agent publishes: periodic statuses
interleaved with refusals and the statuses sent at once for them (what `rerun mcap check --full`
flagged as row-order conflicts on /mirrax/status), on a simulated clock that stands still within a
tick and on one that moves on within it, as a wall clock does."""

from __future__ import annotations

import math
from collections import defaultdict

import pytest

from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.agent.status import STAMP_STEP_S, TopicStamps
from robot_agent.wire import messages as m


class CreepingClock(SimClock):
    """A simulated clock that moves on by ``creep_s`` at every reading, as wall time passes
    while a tick runs (the tick's ``now`` is then older than a later ``clock.now()``)."""

    def __init__(self, start: float, creep_s: float) -> None:
        super().__init__(start=start)
        self.creep_s = creep_s

    def now(self) -> float:
        t = super().now()
        self.advance_to(t + self.creep_s)
        return t


class StampWire:
    """Stands in for the agent's Zenoh bus: the header stamps (ns) of everything published, by topic."""

    def __init__(self) -> None:
        self.stamps: dict[str, list[int]] = defaultdict(list)
        self.statuses = 0

    def publish(self, topic: str, msg) -> None:
        if topic == "tf":  # no header of its own: each transform's
            stamps = {t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec for t in msg.transforms}
            assert len(stamps) == 1, "one tf message, one stamp"
            self.stamps[topic].append(stamps.pop())
        else:
            self.stamps[topic].append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def declare_latched(self, *_a) -> None:
        pass


def run_with_refusals(agent: Agent, seconds: float) -> None:
    """Drive, and every few ticks send commands the robot refuses (twists far beyond its limits,
    legs while it drives), sometimes in bursts faster than the agent sends statuses at once."""
    end = agent.clock.now() + seconds
    k = 0
    while agent.clock.now() < end:
        k += 1
        agent.submit("cmd_vel", m.twist(0.2, 0.0, 0.0))
        if k % 3 == 0:
            agent.submit("cmd_vel", m.twist(50.0 + k, 0.0, 0.0))  # refused: beyond twice the top speed
        if k % 7 == 0:
            agent.submit("cmd_legs", m.joint_state(["leg_1"], [0.3 + 0.01 * k]))  # refused: driving
        if k % 25 == 0:
            for i in range(6):  # a burst: some at once, the rest in the next periodic status
                agent.submit("cmd_vel", m.twist(60.0 + i, 0.0, 0.0))
        agent.run_for(0.01 if k % 2 else 0.03)


def agent_on(desc, world, clock: SimClock) -> tuple[Agent, StampWire]:
    sim = SimulatedMirrax(desc, world, clock.now)
    wire = StampWire()
    return Agent(desc, sim.robot, clock, wire=wire), wire  # type: ignore[arg-type]


@pytest.mark.parametrize("creep_s", [0.0, 2e-5], ids=["still-within-a-tick", "moving-within-a-tick"])
def test_every_topic_stamps_strictly_increase(desc, world, creep_s):
    agent, wire = agent_on(desc, world, CreepingClock(1_800_000_000.0, creep_s))
    run_with_refusals(agent, 6.0)
    assert agent.outcome_seq > 100  # refusals went out all along
    published = wire.stamps
    for topic in ("odom", "joint_states", "tf", "scan_front", "scan_top", "gamma", "status"):
        stamps = published[topic]
        assert len(stamps) > 20, topic
        bad = [(i, a, b) for i, (a, b) in enumerate(zip(stamps, stamps[1:])) if b <= a]
        assert not bad, f"{topic}: {len(bad)} stamps not after the one before, first at {bad[0]}"
    # statuses at once came on top of the periodic 5 Hz, many within a tick of a periodic one
    assert len(published["status"]) > 5 * 6.0 * 1.5


def test_a_stamp_moves_on_only_when_it_must():
    stamps = TopicStamps()
    t = 1_800_000_000.0
    assert stamps.next("status", t) == t
    assert stamps.next("status", t) == t + STAMP_STEP_S  # the same time again: just after
    assert stamps.next("status", t - 1.0) == t + 2 * STAMP_STEP_S  # earlier: just after too
    assert stamps.next("status", t + 0.2) == t + 0.2  # later: as it is
    assert stamps.next("odom", t) == t  # each topic its own
    assert math.isnan(stamps.next("odom", math.nan)) and stamps.next("odom", t) == t + STAMP_STEP_S
    a, b = m.make_time(t + 0.2), m.make_time(t + 0.2 + STAMP_STEP_S)  # survives the ns header stamp
    assert (b.sec, b.nanosec) > (a.sec, a.nanosec)
