"""Review over a rotated mission: the parts ``MissionRecorder(rotate_bytes=...)`` split it into,
reviewed as one timeline (one duration, seeks across parts both ways, the map built across them),
a part missing in the middle said and gone past, and the load-time snapshots that drive seeks."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from simulated_mission import CaptureWire, run_survey

from groundstation.mapping.mission_map import MapConfig
from groundstation.recording.reader import read_messages
from groundstation.recording.writer import MissionMetadata, MissionRecorder
from groundstation.review import MissionReplay, ReviewError, open_replay
from groundstation.review_files import find_mission
from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.model.urdf import build_urdf
from robot_agent.sim.world import load_world
from robot_agent.wire import messages as m
from robot_agent.wire.session import free_tcp_port

pytestmark = pytest.mark.timeout(240)

SECONDS = 24.0
ROTATE_BYTES = 700_000  # a 24 s survey is about 3.5 MB: five parts or so


def record_rotated(desc, path: Path, seconds: float, rotate_bytes: int, **meta_fields) -> list[Path]:
    """A simulated survey in simulated time, recorded in parts of about ``rotate_bytes``; chunks are
    closed every simulated second, as the live recorder closes them every second."""
    meta = MissionMetadata("MIRRAX", operator="simulation", site="cell", robot_description=build_urdf(desc),
                           **meta_fields)
    clock = SimClock(start=1_800_000_000.0)
    recorder = MissionRecorder(path, meta, rotate_bytes=rotate_bytes, clock_ns=lambda: round(clock.now() * 1e9))
    sim = SimulatedMirrax(desc, load_world(None, desc), clock.now, seed=3)
    second = [math.floor(clock.now())]

    def flush_each_second(topic: str, msg) -> None:
        if topic == "odom" and math.floor(m.header_stamp_s(msg)) != second[0]:
            second[0] = math.floor(m.header_stamp_s(msg))
            recorder.flush()

    agent = Agent(desc, sim.robot, clock, wire=CaptureWire(recorder, flush_each_second))  # type: ignore[arg-type]
    try:
        run_survey(agent, seconds)
    finally:
        recorder.close()
    return recorder.paths


def odom_rows(paths: list[Path]) -> np.ndarray:
    """(stamp, x, y, theta) of every odom message in the files, by stamp, straight from the files."""
    rows = []
    for path in paths:
        for rec in read_messages(path):
            if rec.topic.endswith("/odom"):
                msg = m.decode(rec.data, rec.msgtype)
                rows.append((m.header_stamp_s(msg), *m.odometry_to_pose2d(msg)))
    return np.array(sorted(rows))


def stamps_of(path: Path) -> tuple[float, float]:
    """(first, last) header stamp of the replayed telemetry in one file."""
    stamps = []
    for rec in read_messages(path):
        if rec.topic.rsplit("/", 1)[-1] in ("odom", "joint_states", "scan_front", "scan_top", "gamma", "status"):
            stamps.append(m.header_stamp_s(m.decode(rec.data, rec.msgtype)))
    return min(stamps), max(stamps)


def pose_at(odom: np.ndarray, stamp: float) -> np.ndarray:
    i = int(np.searchsorted(odom[:, 0], stamp, side="right")) - 1
    return odom[max(i, 0), 1:]


def assert_pose(replay: MissionReplay, odom: np.ndarray, t: float) -> None:
    replay.seek(t)
    got = replay.snapshot().pose
    want = pose_at(odom, replay.start_stamp + t)
    assert got is not None and math.hypot(got[0] - want[0], got[1] - want[1]) < 1e-9, (t, got, want)
    assert abs(math.remainder(got[2] - want[2], math.tau)) < 1e-9


def same_map(a: MissionReplay, b: MissionReplay) -> None:
    ma, mb = a.map_view.map, b.map_view.map
    assert len(ma.voxels) == len(mb.voxels) and ma.stats.scans_placed == mb.stats.scans_placed
    assert set(ma.all_chunks()) == set(mb.all_chunks())
    assert np.array_equal(np.sort(ma.voxels.points(), axis=0), np.sort(mb.voxels.points(), axis=0))
    ga, gb = ma.gamma.arrays(), mb.gamma.arrays()
    assert len(ma.gamma) == len(mb.gamma) and ma.gamma.total == mb.gamma.total
    assert np.array_equal(ga.stamps, gb.stamps) and np.array_equal(ga.positions, gb.positions)
    assert np.array_equal(ga.boresights, gb.boresights) and np.array_equal(ga.counts, gb.counts)
    assert len(ma.track.rates) == len(mb.track.rates) and a.track_xy() == b.track_xy()


@pytest.fixture(scope="module")
def parts(desc, tmp_path_factory) -> list[Path]:
    paths = record_rotated(desc, tmp_path_factory.mktemp("rotated") / "survey.mcap", SECONDS, ROTATE_BYTES)
    assert len(paths) >= 4, f"the survey was not rotated into enough parts: {paths}"
    return paths


@pytest.fixture(scope="module")
def odom(parts) -> np.ndarray:
    return odom_rows(parts)


@pytest.fixture(scope="module")
def replay(desc, parts):
    r = MissionReplay(parts[0], desc, snapshot_s=2.0)
    yield r
    r.close()


def test_the_parts_are_one_timeline(desc, parts, replay):
    assert [p.name for p in parts[:3]] == ["survey.mcap", "survey-002.mcap", "survey-003.mcap"]
    assert replay.parts == parts and replay.complete and not replay.load_notices
    spans = [stamps_of(p) for p in parts]
    # one duration: the parts' own durations and the (one message long) hand-overs between them
    handovers = sum(b[0] - a[1] for a, b in zip(spans, spans[1:]))
    assert 0 <= handovers < 0.05 * len(parts)
    first_odom = min(m.header_stamp_s(m.decode(r.data, r.msgtype)) for r in read_messages(parts[0])
                     if r.topic.endswith("/odom"))
    total = sum(b - a for a, b in spans) - (first_odom - spans[0][0]) + handovers
    assert replay.duration == pytest.approx(total, abs=1e-6)
    assert SECONDS - 1.0 < replay.duration < SECONDS + 1.0
    assert replay.messages == sum(sum(1 for _ in read_messages(p)) for p in parts)
    # any part, or the folder, opens the same mission
    for given in (parts[2], parts[-1], parts[0].parent):
        assert find_mission(given).paths == parts
    shown: list[tuple[str, float, float | None]] = []
    other = open_replay(parts[0].parent, desc, snapshot_s=2.0, progress=lambda *a: shown.append(a))
    try:
        assert other.duration == replay.duration and other.parts == parts
    finally:
        other.close()
    # the load's progress: messages read, then mission seconds indexed, up to the whole mission
    stages = [s for s, *_ in shown]
    assert stages[0] == "reading" and stages[-1] == "indexing" and stages.index("indexing") > 0
    assert shown[stages.index("indexing") - 1][1] == other.messages
    indexed = [done for s, done, _ in shown if s == "indexing"]
    assert indexed == sorted(indexed) and len(indexed) > 10 and indexed[-1] == other.duration


def test_pose_in_every_part_is_the_recorded_odom(replay, odom):
    for span in replay.part_spans:
        for f in (0.1, 0.5, 0.9):
            t = max(0.0, span.first_t + f * (span.last_t - span.first_t))
            assert_pose(replay, odom, t)


def test_seeks_across_part_boundaries_both_ways(desc, parts, replay, odom):
    straight = MissionReplay(parts[0], desc, snapshot_s=1e9)  # no snapshots: every forward seek feeds on
    try:
        ends = [s.last_t for s in replay.part_spans[:-1]]
        last_part = replay.part_spans[-1]
        t_late = 0.5 * (last_part.first_t + last_part.last_t)
        gen = replay.map_generation
        for t in (t_late, ends[0] + 0.05, ends[0] - 0.05, t_late, ends[-1] + 0.05, 0.3):
            assert_pose(replay, odom, t)
            assert replay.last_seek_s < 2.0
        assert replay.map_generation > gen  # the long jumps restored snapshots, forward and back
        for t in (ends[1] + 0.05, t_late):
            replay.seek(t)
            straight.seek(t)
            same_map(replay, straight)
    finally:
        straight.close()


def test_a_long_forward_seek_starts_from_a_snapshot(replay):
    replay.seek(0.0)
    gen = replay.map_generation
    replay.seek(replay.duration - 0.5)
    assert replay.map_generation == gen + 1
    assert replay.snapshots.at_or_before(replay.start_stamp + replay.duration - 0.5).stamp > replay.start_stamp + 10
    fed_after = replay._state.cursor - replay.snapshots.at_or_before(replay.start_stamp + replay.t).cursor
    assert fed_after < 0.2 * len(replay._stamps)  # only what follows the snapshot was fed


def test_a_missing_middle_part_is_said_and_gone_past(desc, parts, odom, tmp_path):
    for p in parts:
        shutil.copy(p, tmp_path / p.name)
    (tmp_path / "survey-002.mcap").unlink()
    replay = open_replay(tmp_path / "survey-003.mcap", desc, snapshot_s=2.0)
    try:
        assert not replay.complete and replay.mission.missing == [2]
        notice = next(n for n in replay.load_notices if "missing" in n.title)
        assert notice.title == "Part 2 of the mission missing" and "survey-002.mcap not found" in notice.body
        gap = (stamps_of(parts[0])[1] - replay.start_stamp, stamps_of(parts[2])[0] - replay.start_stamp)
        assert f"no data from t = {gap[0]:.1f} s to {gap[1]:.1f} s" in notice.body
        assert replay.duration == pytest.approx(odom[-1, 0] - odom[0, 0], abs=0.1)
        third = replay.part_spans[1]
        assert third.number == 3
        for t in (0.5 * (third.first_t + third.last_t), 0.2, replay.duration - 0.1):
            assert_pose(replay, odom, t)
    finally:
        replay.close()


def test_a_part_cut_short_is_said_and_gone_past(desc, parts, odom, tmp_path):
    for p in parts:
        shutil.copy(p, tmp_path / p.name)
    cut = tmp_path / parts[1].name
    cut.write_bytes(cut.read_bytes()[: int(cut.stat().st_size * 0.6)])
    replay = open_replay(tmp_path, desc, snapshot_s=2.0)
    try:
        assert not replay.complete and not replay.mission.missing
        notice = next(n for n in replay.load_notices if n.title == "Recording truncated")
        second = replay.part_spans[1]
        assert notice.body.startswith(f"{parts[1].name} ends early or is damaged")
        assert f"its data ends at t = {second.last_t:.1f} s and the next part's goes on" in notice.body
        assert second.last_t < stamps_of(parts[1])[1] - replay.start_stamp - 0.5  # data was lost there
        third = replay.part_spans[2]
        for t in (0.5 * (third.first_t + third.last_t), second.first_t + 0.1, replay.duration - 0.1):
            assert_pose(replay, odom, t)
    finally:
        replay.close()


def test_a_stale_part_of_another_mission_is_left_out(desc, parts, tmp_path):
    shutil.copy(parts[0], tmp_path / "survey.mcap")
    shutil.copy(parts[1], tmp_path / "survey-002.mcap")
    path = tmp_path / "elsewhere.mcap"
    # another mission (its own start: two started within the same second would look like one)
    others = record_rotated(desc, path, 5.0, 150_000, started="2020-01-01T00:00:00+00:00")
    assert len(others) >= 2
    shutil.move(tmp_path / "elsewhere-002.mcap", tmp_path / "survey-003.mcap")
    mission = find_mission(tmp_path / "survey.mcap")
    assert [p.path.name for p in mission.parts] == ["survey.mcap", "survey-002.mcap"]
    assert mission.left_out and "survey-003.mcap: a part of another mission" in mission.left_out[0]
    with pytest.raises(ReviewError, match="2 missions in the folder"):
        find_mission(tmp_path)


def test_a_restored_gamma_layer_is_the_straight_one_after_it_wraps(desc, parts):
    config = MapConfig(gamma_capacity=37)  # 24 s of 10 Hz readings wrap it six times
    jumpy = MissionReplay(parts[0], desc, map_config=config, snapshot_s=1.0)
    straight = MissionReplay(parts[0], desc, map_config=config, snapshot_s=1e9)
    try:
        for t in (5.05, 11.5, jumpy.duration - 2.0):
            jumpy.seek(jumpy.duration)
            jumpy.seek(t)  # back: from a snapshot
            straight.seek(t)
            assert jumpy.map_view.map.gamma.total > 37
            same_map(jumpy, straight)
    finally:
        jumpy.close()
        straight.close()


def test_snapshots_stay_within_their_budget(desc, parts, odom):
    one = MissionReplay(parts[0], desc, snapshot_s=0.5)
    budget = one.snapshots.nbytes // 5
    small = MissionReplay(parts[0], desc, snapshot_s=0.5, snapshot_budget_bytes=budget)
    try:
        assert small.snapshots.nbytes <= budget and small.snapshots.thinned >= 2
        assert small.snapshots.interval_s >= 2.0 and len(small.snapshots.snapshots) >= 3
        for t in (small.duration - 1.0, 3.0, 15.0):
            assert_pose(small, odom, t)
            one.seek(t)
            same_map(small, one)
    finally:
        one.close()
        small.close()


def test_folders_without_one_mission_are_one_line_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ReviewError, match="no mission in the folder"):
        find_mission(empty)
    (empty / "notes.mcap").write_text("not a recording")
    with pytest.raises(ReviewError, match=r"no mission in the folder \(1 .mcap file, none readable\)"):
        find_mission(empty)
    mirrax = str(Path(sys.executable).with_name("mirrax"))
    out = subprocess.run([mirrax, "review", str(empty), "--port", "0"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mirrax review:") and "no mission in the folder" in lines[0]


def test_mirrax_review_opens_the_folder(parts):
    from e2e import mirrax_serving

    port = free_tcp_port()
    with mirrax_serving("review", str(parts[0].parent), "--port", str(port), timeout=120) as review:
        line = review.lines[0]
        assert f"survey: {len(parts)} parts" in line and "complete" in line, line
    assert review.proc.returncode == 0, "".join(review.stderr)[-2000:]
    assert "indexing mission" in "".join(review.stderr)
