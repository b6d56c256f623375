"""Stop-and-scan: the top LiDAR enters the 3D map only during a stationary sweep, marked by the
robot's own status (RobotStatus.sweeping), and the station's map and the export agree."""

from __future__ import annotations

import math

import numpy as np
import pytest
from simulated_mission import record_simulated_mission

from groundstation.export import rebuild_map
from groundstation.mapping.sweeps import SweepTimeline
from groundstation.recording.reader import read_messages
from robot_agent.wire import messages as m

pytestmark = pytest.mark.timeout(300)


def test_the_timeline_holds_the_marked_intervals():
    t = SweepTimeline()
    assert t.covers(5.0)  # a mission from before the field: every scan, as it was
    for stamp, sweeping in ((1.0, False), (2.0, True), (2.2, True), (4.0, False), (6.0, True)):
        t.note(stamp, sweeping)
    assert [t.covers(s) for s in (1.5, 2.0, 3.0, 4.0, 4.1, 5.9, 6.0, 100.0)] == [
        False, True, True, True, False, False, True, True]  # the last sweep is still open


@pytest.fixture(scope="module")
def survey(desc, tmp_path_factory):
    path = tmp_path_factory.mktemp("sweeps") / "survey.mcap"
    record_simulated_mission(desc, path, 30.0)  # sweep, drive 1 m, sweep, ...
    return path


def test_top_scans_on_the_move_stay_out_of_the_map(desc, survey):
    store = m.typestore()
    speeds: list[tuple[float, float]] = []  # (stamp, base speed) from odom
    top: list[float] = []
    sweeping: list[tuple[float, bool]] = []
    for rec in read_messages(survey):
        name = rec.topic.rsplit("/", 1)[-1]
        if name == "odom":
            msg = store.deserialize_cdr(rec.data, rec.msgtype)
            speeds.append((m.header_stamp_s(msg), math.hypot(msg.twist.twist.linear.x, msg.twist.twist.linear.y)))
        elif name == "scan_top":
            top.append(m.header_stamp_s(store.deserialize_cdr(rec.data, rec.msgtype)))
        elif name == "status":
            msg = m.decode(rec.data, rec.msgtype)
            sweeping.append((m.header_stamp_s(msg), bool(msg.sweeping)))
    assert any(s for _, s in sweeping) and not all(s for _, s in sweeping)
    stamps, v = (np.array(a) for a in zip(*speeds, strict=True))
    moving = [t for t in top if v[min(np.searchsorted(stamps, t), len(v) - 1)] > 0.01]
    assert len(moving) > 50  # the survey drives with the top LiDAR on

    rebuilt = rebuild_map(desc, survey)
    stats = rebuilt.mission_map.stats
    timeline = rebuilt.mission_map.sweeps
    assert not any(timeline.covers(t) for t in moving)  # none taken on the move is mapped
    outside = sum(not timeline.covers(t) for t in top)
    assert stats.scans_outside_sweeps == outside > len(moving)  # the pan's moves to and from a sweep too
    mapped_top = len(top) - outside
    assert mapped_top > 100
    # the sweeps are the ones the robot made: each about as long as the pan's 180 deg at 0.6 rad/s
    spans = np.array(timeline.ends) - np.array(timeline.starts[:len(timeline.ends)])
    assert len(spans) >= 1 and np.allclose(spans, math.pi / 0.6, atol=0.1), spans


def test_a_slow_estimate_is_run_less_often(desc):
    """The live map spaces estimates by ESTIMATE_DUTY times the last one's time, so that a 1 s
    estimate takes at most a fifth of the station's time (its web app and link share the GIL)."""
    from groundstation.mapping.mission_map import ESTIMATE_DUTY, MapConfig, MissionMap
    from robot_agent.model.detector import GammaReading

    mm = MissionMap(desc, MapConfig(estimate_period_s=2.0))
    for i in range(20):
        mm.add_gamma(GammaReading(float(i), 5, 0.1, 0.1, np.array([0.0, 0.0, 0.2]), np.array([1.0, 0.0, 0.0])))
    assert mm.begin_estimate(100.0) is not None  # the first is due at once
    mm.stats.estimate_ms = 1000.0  # it took 1 s
    mm.add_gamma(GammaReading(21.0, 5, 0.1, 0.1, np.array([0.0, 0.0, 0.2]), np.array([1.0, 0.0, 0.0])))
    assert mm.begin_estimate(100.0 + 2.5) is None  # past estimate_period_s, not past 5 x 1 s
    assert mm.begin_estimate(100.0 + ESTIMATE_DUTY * 1.0 + 0.01) is not None
