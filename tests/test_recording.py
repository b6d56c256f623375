"""Mission recording to MCAP: read back by rosbags and by the mcap reader, killed writers, repair."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader
from simulated_mission import agent_on_loopback
from waiting import until

from groundstation.recording.live import NamespaceRecorder
from groundstation.recording.reader import MissionFileError, inspect, read_messages
from groundstation.recording.writer import MissionMetadata, MissionRecorder
from robot_agent.model.urdf import build_urdf
from robot_agent.wire import messages as m
from robot_agent.wire.keys import nominal_rate_hz
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.timeout(90)
MIRRAX = str(Path(sys.executable).with_name("mirrax"))
TELEMETRY = ("odom", "joint_states", "tf", "scan_front", "scan_top", "gamma", "status")


@pytest.fixture
def robot(desc):
    """A simulated agent publishing in real time on a free loopback port."""
    with agent_on_loopback(desc, "rec") as (agent, _wire, endpoint):
        yield agent, endpoint


def record_for(desc, endpoint: str, path: Path, seconds: float, **kw) -> MissionRecorder:
    client = Bus.open(ZenohOptions.tool(connect=[endpoint]), "rec")
    meta = MissionMetadata("MIRRAX", operator="test", site="cell", namespace="rec", robot_description=build_urdf(desc))
    rec = MissionRecorder(path, meta, **kw)
    live = NamespaceRecorder(client.session, "rec", rec)
    try:
        client.wait_matched("cmd_vel", 2.0)
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            client.publish("cmd_vel", m.twist(0.2, 0.0, 0.0))  # commands are recorded too
            time.sleep(0.05)
    finally:
        live.close()
        rec.close()
        client.close()
    return rec


@contextmanager
def mirrax_record(path: Path, endpoint: str) -> Iterator[subprocess.Popen]:
    """``mirrax record`` in its own process, killed on the way out unless the block stopped it."""
    proc = subprocess.Popen([MIRRAX, "record", "--out", str(path), "--ns", "rec", "--connect", endpoint],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def stop_recording(proc: subprocess.Popen) -> None:
    """SIGTERM, as a service manager stops it: the recorder finishes its file and exits 0."""
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]


def test_recorded_mission_opens_in_rosbags_and_mcap(desc, robot, tmp_path):
    _agent, endpoint = robot
    path = tmp_path / "mission.mcap"
    rec = record_for(desc, endpoint, path, 3.0)
    assert rec.paths == [path]
    # the mcap reader: ROS 2 profile, ros2msg schemas, cdr, zstd chunks, metadata
    with path.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
        assert meta["mission"]["operator"] == "test" and meta["mission"]["site"] == "cell"
        assert "end" in meta["mission_end"]
        assert [a.name for a in reader.iter_attachments()] == ["robot_description.urdf"]
        counts = Counter(ch.topic for _s, ch, _m in reader.iter_messages())
    for topic in TELEMETRY:
        expected = nominal_rate_hz(topic, desc) * 3.0
        assert counts[f"/rec/{topic}"] == pytest.approx(expected, rel=0.3), topic
    assert counts["/rec/cmd_vel"] > 40
    # rosbags: every topic decodes with the message definitions stored in the file
    store = m.typestore()
    decoded = Counter()
    with RosbagsReader(path) as bag:
        for conn, _t, raw in bag.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            decoded[conn.topic] += 1
            if conn.topic == "/rec/odom":
                assert msg.header.frame_id == "map"  # the pose estimate (tf: map -> odom -> base_link)
        assert {c.topic for c in bag.connections} >= {f"/rec/{t}" for t in TELEMETRY}
    assert decoded == counts


def test_killed_recorder_is_readable_and_repairable(desc, robot, tmp_path):
    _agent, endpoint = robot
    path = tmp_path / "killed.mcap"
    with mirrax_record(path, endpoint) as proc:
        def recorded() -> bool:  # a few closed chunks on disk (the recorder may be slow to start)
            try:
                return inspect(path).messages > 100
            except MissionFileError:
                return False

        assert until(recorded, 90.0, 0.2), "the recorder wrote nothing worth killing"
        killed_at = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    report = inspect(path)
    assert not report.complete and report.messages > 100
    last = max(msg.log_time_ns for msg in read_messages(path))
    # chunks are closed at least every second: at most ~1 s of data is lost
    assert (killed_at - last) / 1e9 < 1.5
    original = path.read_bytes()
    out = subprocess.run([MIRRAX, "record", "--repair", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr  # a killed writer's complete chunks all read: nothing lost
    assert f"kept {report.messages} messages" in out.stdout and "nothing lost" in out.stdout
    assert path.read_bytes() == original  # the repair is a new file; the original is kept as it was
    repaired = path.with_name("killed.repaired.mcap")
    fixed = inspect(repaired)
    assert fixed.complete and fixed.messages == report.messages
    assert fixed.metadata["mission_end"]["repaired"] == "true"
    with RosbagsReader(repaired) as bag:
        assert bag.message_count == report.messages


def test_truncated_at_any_byte(desc, robot, tmp_path):
    _agent, endpoint = robot
    path = tmp_path / "whole.mcap"
    record_for(desc, endpoint, path, 2.0, flush_interval_s=0.25)
    data = path.read_bytes()
    total = inspect(path).messages
    previous = 0
    for cut in range(64, len(data), max(1, len(data) // 40)):
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        r = inspect(part)
        assert not r.complete and r.error
        assert previous <= r.messages <= total  # more bytes never read fewer messages
        previous = r.messages
    assert previous > 0.8 * total


def test_not_an_mcap_file(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("this is not a recording")
    with pytest.raises(MissionFileError, match="not an MCAP file"):
        inspect(bad)
    out = subprocess.run([MIRRAX, "record", "--repair", str(bad)], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "not an MCAP file" in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_rotation_by_size(desc, robot, tmp_path):
    _agent, endpoint = robot
    rec = record_for(desc, endpoint, tmp_path / "rot.mcap", 3.0, rotate_bytes=150_000)
    assert len(rec.paths) >= 2
    reports = [inspect(p) for p in rec.paths]
    assert all(r.complete for r in reports)
    assert sum(r.messages for r in reports) == rec.messages
    assert [r.metadata["mission"]["part"] for r in reports] == [str(i + 1) for i in range(len(reports))]
    for p in rec.paths:  # each part opens with the latched topics, where a ROS 2 viewer looks for them
        first = [msg.topic for _, msg in zip(range(2), read_messages(p), strict=False)]
        assert first == ["/rec/robot_description", "/rec/tf_static"], p.name


def test_mirrax_record_keeps_recording_when_the_station_dies(desc, robot, tmp_path):
    """The recorder is its own process: a station killed outright (SIGKILL) takes nothing with it."""
    from e2e import mirrax_serving

    _agent, endpoint = robot
    path = tmp_path / "alone.mcap"
    with mirrax_record(path, endpoint) as recorder:
        with mirrax_serving("station", "--connect", endpoint, "--ns", "rec", "--port", str(free_tcp_port()),
                            "--no-record") as station:
            assert until(lambda: path.exists() and path.stat().st_size > 50_000, 60, step=0.1)
            station.proc.kill()
            station.proc.wait(timeout=10)
            killed_ns = time.time_ns()
        assert until(lambda: inspect(path).messages > 0 and max(
            msg.log_time_ns for msg in read_messages(path)) > killed_ns + 2e9, 60, step=0.5), \
            "the recorder stopped writing when the station died"
        assert recorder.poll() is None
        stop_recording(recorder)
    report = inspect(path)
    assert report.complete
    assert max(msg.log_time_ns for msg in read_messages(path)) > killed_ns + 2e9


def test_a_second_clients_commands_reach_the_robot_and_the_file(desc, robot, tmp_path):
    """One bus: the recorder (its own process) hears what another client sends the robot, as a
    second station or a ROS bridge would send it, every message of it."""
    agent, endpoint = robot
    wire = agent.wire
    at_robot: list[float] = []
    wire.subscribe("cmd_vel", lambda msg, _raw: at_robot.append(msg.angular.z))
    path = tmp_path / "bridged.mcap"
    bridge = Bus.open(ZenohOptions.tool(connect=[endpoint]), "rec")
    with mirrax_record(path, endpoint) as recorder:
        assert until(lambda: path.exists() and inspect(path).messages > 0, 60, step=0.1), "the recorder never wrote"
        assert bridge.wait_matched("cmd_vel", 10.0)
        sent = [i * 1e-4 for i in range(1, 201)]  # turn rates too small to matter, each its own
        for wz in sent:
            bridge.publish("cmd_vel", m.twist(0.0, 0.0, wz))
        assert until(lambda: len(at_robot) >= len(sent), 30, step=0.05), len(at_robot)

        def recorded() -> list[float]:
            store = m.typestore()
            return [store.deserialize_cdr(msg.data, "geometry_msgs/msg/Twist").angular.z
                    for msg in read_messages(path) if msg.topic == "/rec/cmd_vel"]

        assert until(lambda: len(recorded()) >= len(sent), 30, step=0.2), len(recorded())
        stop_recording(recorder)
    bridge.close()
    assert at_robot == sent
    assert recorded() == sent  # all 200, in the order sent


def test_mirrax_record_waits_for_the_robot_and_says_so(desc, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    path = tmp_path / "early.mcap"
    with mirrax_record(path, endpoint) as recorder:
        line = recorder.stderr.readline()  # blocks until the recorder says something
        assert f"waiting for the robot at {endpoint}" in line, line
        assert recorder.poll() is None and not path.exists()
        with agent_on_loopback(desc, "rec", endpoint):
            assert until(lambda: path.exists() and inspect(path).messages > 100, 90, step=0.2)
            stop_recording(recorder)
    assert inspect(path).complete
