"""Recording faults: a full disk, a read-only folder, an existing file. Each is one line naming the
file, nothing already on disk is lost, the robot's side is not affected, and shutdown does not hang.

The full disk and the read-only folder are real: small tmpfs mounts (the tests run as root; they
skip where mounting is not allowed), unmounted after each test.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from e2e import ROOT, mirrax_serving
from simulated_mission import agent_on_loopback
from waiting import until

from groundstation.recording.reader import read_messages
from groundstation.recording.writer import MissionMetadata, MissionRecorder, RecordingError, RecordingHealth
from groundstation.status_text import recording_text, status_html
from robot_agent.wire.session import free_tcp_port

pytestmark = pytest.mark.timeout(120)
NO_SPACE = os.strerror(28)  # ENOSPC: "No space left on device"
READ_ONLY = os.strerror(30)  # EROFS: "Read-only file system"


@contextlib.contextmanager
def tmpfs(where: Path, size: str, *options: str) -> Iterator[Path]:
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join([f"size={size}", *options]), "tmpfs", str(where)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def meta() -> MissionMetadata:
    return MissionMetadata("MIRRAX", operator="test", namespace="rec")


def mirrax(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mirrax.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)


def one_line_error(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    return lines[-1]


def test_an_existing_out_is_refused_and_left_as_it_was(tmp_path):
    old = tmp_path / "mission.mcap"
    old.write_bytes(b"yesterday's mission")
    with pytest.raises(RecordingError, match="mission.mcap: exists"):
        MissionRecorder(old, meta())
    done = mirrax("record", "--out", str(old), "--connect", f"tcp/127.0.0.1:{free_tcp_port()}")
    assert done.returncode == 2
    assert "exists" in one_line_error(done.stderr) and str(old) in done.stderr
    assert old.read_bytes() == b"yesterday's mission"


def test_two_missions_in_one_second_get_two_files(tmp_path):
    first, second = MissionRecorder(tmp_path, meta(), directory=True), MissionRecorder(tmp_path, meta(), directory=True)
    try:
        assert first.path != second.path
    finally:
        first.close()
        second.close()
    assert len(list(tmp_path.glob("mission-*.mcap"))) == 2


def test_a_read_only_folder_is_one_line_from_record_and_station(tmp_path):
    with tmpfs(tmp_path / "ro", "1m", "ro") as ro:
        with pytest.raises(RecordingError, match=READ_ONLY):
            MissionRecorder(ro / "m.mcap", meta())
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"  # nobody there: the recorder fails before it matters
        done = mirrax("record", "--out", str(ro / "m.mcap"), "--connect", endpoint)
        assert done.returncode == 2
        line = one_line_error(done.stderr)
        assert READ_ONLY in line and str(ro) in line, line
        done = mirrax("station", "--record", str(ro / "missions"), "--connect", endpoint,
                      "--port", str(free_tcp_port()))
        assert done.returncode == 2
        line = one_line_error(done.stderr)
        assert READ_ONLY in line and "--no-record" in line, line


def test_a_full_disk_stops_the_recording_keeps_what_was_written_and_says_so(tmp_path):
    with tmpfs(tmp_path / "small", "256k") as small:
        rec = MissionRecorder(small / "m.mcap", meta(), flush_interval_s=0.1)
        payload = os.urandom(2000)  # incompressible: the disk fills
        for written in range(1, 2001):
            rec.write("cmd_vel", payload)  # never raises into the caller (Zenoh's thread)
            if written % 20 == 0:
                rec.flush()
            if rec.health().error:
                break
        h = rec.health()
        assert h.error is not None and NO_SPACE in h.error and "m.mcap" in h.error, h
        rec.write("cmd_vel", payload)
        assert rec.health().lost >= 1
        t0 = time.monotonic()
        rec.close()  # neither raises nor hangs
        assert time.monotonic() - t0 < 5
        kept = sum(1 for _ in read_messages(small / "m.mcap"))
        assert 0 < kept <= h.messages
        print(f"\ndisk full after {h.messages} messages; {kept} readable on disk; {h.error}")
        assert "STOPPED" in recording_text(h) and NO_SPACE in recording_text(h)


def test_the_station_shows_a_stopped_recording_as_text():
    from groundstation.link import Snapshot

    h = RecordingHealth(Path("/x/mission-<b>.mcap"), 10, 5, 0.0, 1.0, "/x/mission-<b>.mcap: No space left", 3)
    html = status_html(Snapshot(), {}, pilot=None, recording=h)
    assert "recording STOPPED" in html and "&lt;b&gt;" in html and "<b>.mcap" not in html


@pytest.fixture
def robot_endpoint(desc):
    with agent_on_loopback(desc, "rec") as (_agent, _wire, endpoint):
        yield endpoint


def test_mirrax_record_on_a_full_disk_stops_with_one_line(robot_endpoint, tmp_path):
    with tmpfs(tmp_path / "small", "512k") as small:
        proc = subprocess.Popen([sys.executable, "-m", "mirrax.cli", "record", "--out", str(small / "m.mcap"),
                                 "--ns", "rec", "--connect", robot_endpoint], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _, stderr = proc.communicate(timeout=90)  # the robot's scans fill 512 kB within seconds
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 2, stderr[-2000:]
        line = one_line_error(stderr)
        assert line.startswith("mirrax record: recording stopped:") and NO_SPACE in line, line
        assert sum(1 for _ in read_messages(small / "m.mcap")) > 0


def test_the_station_on_a_full_disk_tells_and_stops_on_sigterm(robot_endpoint, tmp_path):
    with tmpfs(tmp_path / "small", "512k") as small:
        with mirrax_serving("station", "--connect", robot_endpoint, "--ns", "rec", "--port", str(free_tcp_port()),
                            "--record", str(small)) as station:
            assert until(lambda: "recording stopped" in "".join(station.stderr), 60, step=0.2), \
                "".join(station.stderr)[-2000:]  # the station's log says so (and every browser, as a notice)
            station.proc.send_signal(signal.SIGTERM)
            assert until(lambda: station.proc.poll() is not None, 20, step=0.1), "SIGTERM hung with the disk full"
        assert "Traceback" not in "".join(station.stderr)
