"""Mission review: a recorded simulated mission replayed at chosen times, in process and through
``mirrax review`` in a headless Chromium."""

from __future__ import annotations

import contextlib
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from simulated_mission import agent_on_loopback

from groundstation.recording.live import NamespaceRecorder
from groundstation.recording.reader import read_messages
from groundstation.recording.writer import MissionMetadata, MissionRecorder
from groundstation.review import MissionReplay, ReviewError, open_replay
from robot_agent.model.urdf import build_urdf
from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.timeout(150)

ROOT = Path(__file__).resolve().parents[1]
NS = "rev"


def record_mission(desc, path: Path, seconds: float = 3.0, vx: float = 0.2, inject=None) -> Path:
    """A simulated agent on a free loopback port, driven forward with cmd_vel while recorded;
    ``inject(wire)``, if given, is called at every step with the agent's own bus."""
    with agent_on_loopback(desc, NS) as (_agent, wire, endpoint):
        client = Bus.open(ZenohOptions.tool(connect=[endpoint]), NS)
        meta = MissionMetadata("MIRRAX", operator="test", site="cell", namespace=NS, robot_description=build_urdf(desc))
        rec = MissionRecorder(path, meta)
        live = NamespaceRecorder(client.session, NS, rec)
        try:
            client.wait_matched("cmd_vel", 2.0)
            time.sleep(0.3)  # a still start
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                client.publish("cmd_vel", m.twist(vx, 0.0, 0.0))
                if inject is not None:
                    inject(wire)
                time.sleep(0.05)
            client.publish("cmd_vel", m.twist(0.0, 0.0, 0.0))
            time.sleep(0.3)
        finally:
            live.close()
            rec.close()
            client.close()
    return path


def recorded_odom(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, poses x y theta) of every odom message in the file, straight from the file."""
    rows = []
    for rec in read_messages(path):
        if rec.topic.endswith("/odom"):
            msg = m.decode(rec.data, rec.msgtype)
            rows.append((m.header_stamp_s(msg), *m.odometry_to_pose2d(msg)))
    rows.sort()
    a = np.array(rows)
    return a[:, 0], a[:, 1:]


def odom_at(odom, stamp: float) -> np.ndarray:
    stamps, poses = odom
    i = int(np.searchsorted(stamps, stamp, side="right")) - 1
    return poses[max(i, 0)]


@pytest.fixture(scope="module")
def mission(desc, tmp_path_factory) -> Path:
    return record_mission(desc, tmp_path_factory.mktemp("review") / "mission.mcap")


@pytest.fixture(scope="module")
def odom(mission):
    return recorded_odom(mission)


# -- unit: MissionReplay --------------------------------------------------------------------------


def test_pose_at_t_is_the_recorded_odom(desc, mission, odom):
    replay = MissionReplay(mission, desc, progress=None)
    try:
        assert 3.0 < replay.duration < 6.0
        moved = odom[1][-1, 0] - odom[1][0, 0]
        assert moved > 0.3, f"the robot drove {moved:.2f} m only"
        # forward, then back, then to the end (a loaded machine records a little less than 3.3 s)
        for t in (0.0, 1.0, 2.5, min(3.3, replay.duration - 0.05), 1.2, replay.duration):
            replay.seek(t)
            assert replay.t == pytest.approx(t)
            pose = replay.snapshot().pose
            want = odom_at(odom, replay.start_stamp + t)
            assert math.hypot(pose[0] - want[0], pose[1] - want[1]) < 0.01, (t, pose, want)
            assert abs(math.remainder(pose[2] - want[2], math.tau)) < 0.01
            assert replay.snapshot().connected
        assert replay.snapshot().status is not None and replay.snapshot().joints
    finally:
        replay.close()


def test_seek_back_then_forward_gives_the_straight_map(desc, mission):
    straight = MissionReplay(mission, desc, progress=None)
    jumpy = MissionReplay(mission, desc, progress=None, snapshot_s=0.5)  # rebuilds start from snapshots
    try:
        t = 0.8 * straight.duration
        straight.seek(t)
        n = straight.map_view.stats.voxels
        assert n > 1000 and straight.map_view.stats.scans_placed > 50
        jumpy.seek(straight.duration)
        gen = jumpy.map_generation
        jumpy.seek(0.3 * t)  # back: rebuilt
        assert jumpy.snapshots.snapshots
        assert jumpy.map_generation == gen + 1
        assert jumpy.map_view.stats.voxels < n
        for step in (0.5, 0.7, 0.85, 1.0):  # forward in steps shorter than FEED_ON_S: fed on
            jumpy.seek(step * t)
        assert jumpy.map_generation == gen + 1
        jumpy.seek(0.75 * t)
        jumpy.seek(t)  # back from a snapshot, then forward
        assert jumpy.map_view.stats.voxels == n
        assert jumpy.map_view.stats.scans_placed == straight.map_view.stats.scans_placed
        assert set(jumpy.map_view.all_chunks()) == set(straight.map_view.all_chunks())
        assert jumpy.last_rebuild_s < 2.0
    finally:
        straight.close()
        jumpy.close()


def test_play_advances_and_stops_at_the_end(desc, mission):
    replay = MissionReplay(mission, desc, progress=None)
    replay.start()
    try:
        replay.request_seek(replay.duration - 0.4)
        deadline = time.monotonic() + 5
        while abs(replay.t - (replay.duration - 0.4)) > 1e-6 and time.monotonic() < deadline:
            time.sleep(0.02)
        replay.set_speed(2.0)
        replay.play()
        deadline = time.monotonic() + 5
        while replay.playing and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not replay.playing and replay.t == pytest.approx(replay.duration)
    finally:
        replay.close()


def test_truncated_and_bad_files(desc, mission, tmp_path):
    data = mission.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    replay = open_replay(cut, desc, progress=None)
    try:
        assert not replay.report.complete
        assert replay.load_notices and replay.load_notices[0].title == "Recording truncated"
        assert 0.5 < replay.duration < MissionReplay(mission, desc, progress=None).duration
    finally:
        replay.close()
    bad = tmp_path / "notes.mcap"
    bad.write_text("this is not a recording")
    with pytest.raises(ReviewError, match="not an MCAP file"):
        open_replay(bad, desc, progress=None)
    with pytest.raises(ReviewError, match="no such file"):
        open_replay(tmp_path / "missing.mcap", desc, progress=None)


def test_cli_errors_are_one_line(mission, tmp_path):
    mirrax = str(Path(sys.executable).with_name("mirrax"))
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n garbage")
    for path, text in ((tmp_path / "missing.mcap", "no such file"), (bad, "not an MCAP file")):
        out = subprocess.run([mirrax, "review", str(path), "--port", "0"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and text in lines[0] and lines[0].startswith("mirrax review:"), out.stderr


# -- end to end: mirrax review in a headless Chromium ---------------------------------------------


@pytest.fixture
def review_server(mission):
    with serve_review(mission) as url:
        yield url


@contextlib.contextmanager
def serve_review(mission: Path):
    """``mirrax review`` on a free port; yields the URL it prints (with its token)."""
    from e2e import mirrax_serving

    port = free_tcp_port()
    with mirrax_serving("review", str(mission), "--port", str(port), timeout=60) as review:
        assert review.port == port
        yield review.url
    assert review.proc.returncode == 0, "".join(review.stderr)[-2000:]


POSE_RE = re.compile(r"t (-?[\d.]+) s / [\d.]+ s · x (-?[\d.]+) m · y (-?[\d.]+) m")


def shown_pose(page) -> tuple[float, float, float] | None:
    text = page.locator("body").inner_text()
    hit = POSE_RE.search(text)
    return tuple(float(v) for v in hit.groups()) if hit else None


def set_time(page, t: float) -> None:
    box = page.get_by_label("Go to time (s)")
    box.click()
    box.press("Control+a")
    box.press_sequentially(f"{t:.2f}")
    box.press("Enter")


def test_review_in_the_browser(review_server, odom, desc, mission):
    from e2e import CHROMIUM, CHROMIUM_ARGS, canvas_png, wait_until
    from PIL import Image  # noqa: F401 - canvas_png needs it
    from playwright.sync_api import sync_playwright

    if not CHROMIUM.exists():
        pytest.skip("chromium is not installed")
    start = MissionReplay(mission, desc, progress=None)
    start_stamp, duration = start.start_stamp, start.duration
    start.close()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_context(viewport={"width": 1100, "height": 720}).new_page()
            page.goto(review_server)
            page.get_by_text("REVIEW", exact=False).first.wait_for(timeout=30_000)
            # no robot: nothing that commands one
            for name in ("SOFTWARE STOP", "Take control", "Apply legs", "Apply arm"):
                assert page.get_by_role("button", name=name, exact=True).count() == 0, name
            assert page.get_by_label("Drive enabled").count() == 0
            assert page.get_by_role("button", name="Play", exact=True).is_visible()
            for t in (2.0, 0.9 * duration, 1.0):
                set_time(page, t)

                def at_t(t=t):
                    got = shown_pose(page)
                    return got if got is not None and abs(got[0] - t) < 0.006 else None

                shown_t, x, y = wait_until(at_t, 10, f"the page at t = {t:.2f} s")
                want = odom_at(odom, start_stamp + shown_t)
                assert math.hypot(x - want[0], y - want[1]) < 0.01, (t, (x, y), want)

            def drawn():
                img = canvas_png(page)
                colours = len(np.unique(img.reshape(-1, 3)[::7], axis=0))
                return colours > 40 and float(img.std()) > 8.0

            wait_until(drawn, 30, "a canvas with the robot, the grid and the map on it", interval=0.5)
            # play runs the clock on
            page.get_by_role("button", name="Play", exact=True).click()
            wait_until(lambda: (shown_pose(page) or (0,))[0] > 1.3, 10, "the time to advance while playing")
            pause = page.get_by_role("button", name="Pause", exact=True)
            if pause.count():  # on a slow machine the short mission may have played to its end already
                pause.click()
        finally:
            browser.close()


# -- robot text in review: shown as text, never run ------------------------------------------------

XSS = '<img src=x onerror="window.__pwned=1">'


def evil_status(seq: int):
    from robot_agent.wire.status import ServoReport, StatusReport

    return StatusReport(stamp=time.time(), mode=XSS, last_command=XSS, last_outcome="refused: " + XSS,
                        outcome_seq=seq, faults=(XSS, "| *x* [y](javascript:alert(1))"),
                        servos=(ServoReport(name=XSS, id=1, fault=XSS),)).to_msg()


def test_review_shows_recorded_robot_text_as_text(desc, tmp_path):
    """A mission whose statuses carry markup in every robot-supplied string: review shows it as
    text, in the status lines, the Status tab and the notices, and runs none of it."""
    from e2e import CHROMIUM, CHROMIUM_ARGS
    from playwright.sync_api import sync_playwright

    if not CHROMIUM.exists():
        pytest.skip("chromium is not installed")
    seq = iter(range(1, 1_000_000))
    evil = record_mission(desc, tmp_path / "evil.mcap", seconds=2.0,
                          inject=lambda wire: wire.publish("status", evil_status(next(seq))))
    replay = MissionReplay(evil, desc, progress=None)
    try:  # a time at which the status in force is a markup-laden one
        at = next(t for t in np.arange(0.5, replay.duration, 0.05)
                  if replay.seek(float(t)) is None and replay.snapshot().status.mode == XSS)
    finally:
        replay.close()
    with serve_review(evil) as url, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_context(viewport={"width": 1100, "height": 720}).new_page()
            page.goto(url)
            page.get_by_text("REVIEW", exact=False).first.wait_for(timeout=30_000)
            set_time(page, float(at))
            page.get_by_text(f"mode {XSS}", exact=False).first.wait_for(timeout=30_000)
            page.get_by_role("tab", name="Status").click()
            page.get_by_text(f"⚠ {XSS}", exact=False).first.wait_for(timeout=10_000)
            page.get_by_text("| *x* [y](javascript:alert(1))", exact=False).first.wait_for(timeout=10_000)
            assert page.evaluate("() => window.__pwned") is None
            assert page.locator("img[src=x]").count() == 0
        finally:
            browser.close()
