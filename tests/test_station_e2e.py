"""End to end: `mirrax demo` in a subprocess, a real headless Chromium through Playwright, and an
independent Zenoh client on the demo's bus that checks what the robot actually did.

The tests share one demo and one pilot browser and run in file order, each leaving the robot
stopped: load -> drive -> refused leg change -> applied leg change -> STOP -> an observer cannot
drive -> the pilot's browser closing stops the robot.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from e2e import CHROMIUM_ARGS, canvas_png, mirrax_serving, open_console, set_drive, wait_until

from groundstation.recording.reader import inspect
from robot_agent.wire.session import free_tcp_port

pytestmark = pytest.mark.timeout(150)

DEG = math.pi / 180


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    web_port, zenoh_port = free_tcp_port(), free_tcp_port()
    missions = tmp_path_factory.mktemp("missions")
    with mirrax_serving("demo", "--port", str(web_port), "--zenoh-port", str(zenoh_port), "--no-gamepad",
                        "--record", str(missions), timeout=60) as demo:
        assert demo.port == web_port  # the URL, with the operator token, once
        yield demo.url, f"tcp/127.0.0.1:{zenoh_port}", demo.lines
    assert len(demo.lines) == 1, f"the demo printed more than its URL line: {demo.lines}"
    # the station recorded the whole session (on by default) and finished the file on exit
    files = sorted(missions.glob("mission-*.mcap"))
    assert len(files) == 1, files
    report = inspect(files[0])
    assert report.complete and report.messages > 1000
    assert {"/mirrax/odom", "/mirrax/scan_top", "/mirrax/cmd_vel", "/mirrax/estop"} <= set(report.topics)


@pytest.fixture(scope="module")
def browser(playwright, chromium):
    b = playwright.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
    yield b
    b.close()


@pytest.fixture(scope="module")
def pilot(browser, demo, robot):
    page = open_console(browser, demo[0])
    yield page
    if not page.is_closed():
        page.context.close()


def test_page_loads_and_canvas_is_not_blank(pilot, robot):
    # The robot and the first map chunks are drawn within a few seconds of connecting.
    def drawn():
        img = canvas_png(pilot)
        colours = len(np.unique(img.reshape(-1, 3)[::7], axis=0))
        return colours > 40 and float(img.std()) > 8.0

    wait_until(drawn, 30, "a canvas with the robot, the grid and the map on it", interval=0.5)
    assert pilot.get_by_role("button", name="SOFTWARE STOP", exact=True).is_visible()
    assert pilot.get_by_role("button", name="Take control", exact=True).is_enabled()


def test_take_control_and_drive_forward_moves_odom(pilot, robot):
    pilot.get_by_role("button", name="Take control", exact=True).click()
    pilot.get_by_role("button", name="Release control", exact=True).wait_for(timeout=10_000)
    x0 = robot.pose()[0]
    set_drive(pilot, 0.2, True)
    wait_until(lambda: robot.pose()[0] > x0 + 0.05, 10, "odom x to grow while driving forward")
    assert robot.status.mode == "driving"


def test_leg_change_while_driving_is_refused_and_shown(pilot, robot):
    assert robot.speed() > 0.02, "the previous test leaves the robot driving"
    pilot.get_by_role("tab", name="Legs").click()
    pilot.get_by_role("button", name="Trapezoid", exact=True).click()
    pilot.get_by_role("button", name="Apply legs", exact=True).click()
    # three clicks in a software-rendered page: seconds on a loaded machine (not a safety figure)
    try:
        wait_until(lambda: any(o.startswith("refused") for o in robot.outcomes("cmd_legs")), 30,
                   "the agent to refuse cmd_legs while driving")
    except AssertionError as exc:  # say what the robot did instead (seen once under load)
        s = robot.status
        raise AssertionError(f"{exc}; cmd_legs outcomes {robot.outcomes('cmd_legs')}, mode "
                             f"{s.mode if s else None}, speed {robot.speed():.3f} m/s, "
                             f"last {s.last_command if s else None}: {s.last_outcome if s else None}") from None
    refusal = next(o for o in robot.outcomes("cmd_legs") if o.startswith("refused"))
    assert "move" in refusal or "stationary" in refusal, refusal
    # The operator sees why: the refusal text in a notification.
    pilot.get_by_text(refusal[:40], exact=False).first.wait_for(timeout=30_000)
    assert abs(robot.leg("leg_1")) < 2 * DEG, "the legs must not have moved"


def test_after_stopping_the_leg_change_applies_and_drawn_legs_move(pilot, robot):
    before = canvas_png(pilot)
    set_drive(pilot, 0.0, False)
    wait_until(lambda: robot.speed() < 0.01, 10, "the robot to stop")
    robot.wait_mode("idle")
    pilot.get_by_role("tab", name="Legs").click()
    pilot.get_by_role("button", name="Trapezoid", exact=True).click()
    pilot.get_by_text("Target (70°, -70°)", exact=False).first.wait_for(timeout=10_000)
    pilot.get_by_role("button", name="Apply legs", exact=True).click()
    wait_until(lambda: "accepted" in robot.outcomes("cmd_legs")[-1:], 10, "cmd_legs accepted")
    # 20 s: the simulated clock runs slower than real time while Chromium renders in software.
    try:
        wait_until(lambda: abs(robot.leg("leg_1") - 70 * DEG) < 1.5 * DEG
                   and abs(robot.leg("leg_2") + 70 * DEG) < 1.5 * DEG,
                   20, "joint_states legs at the trapezoid (70, -70) deg")
    except AssertionError as exc:
        legs = (robot.leg("leg_1") / DEG, robot.leg("leg_2") / DEG)
        raise AssertionError(f"{exc}; legs at ({legs[0]:.1f}, {legs[1]:.1f}) deg, cmd_legs outcomes "
                             f"{robot.outcomes('cmd_legs')}, mode {robot.status.mode}") from None
    # The page's robot follows: its drawn leg angles, and the picture itself.
    pilot.get_by_text("drawn legs φ1 70.0°, φ2 -70.0°", exact=False).first.wait_for(timeout=10_000)
    after = canvas_png(pilot)
    changed = np.abs(after.astype(int) - before.astype(int)).max(axis=2) > 30
    assert changed.mean() > 0.002, "the drawing did not change when the legs moved"
    robot.wait_mode("idle")


def test_stop_stops_the_robot_and_latches(pilot, robot):
    set_drive(pilot, 0.2, True)
    wait_until(lambda: robot.speed() > 0.05, 10, "the robot driving again")
    pilot.get_by_role("button", name="SOFTWARE STOP", exact=True).click()
    wait_until(lambda: robot.status.estop, 3, "status estop true")
    wait_until(lambda: robot.speed() < 0.01, 3, "odom speed ~0 after STOP")
    pilot.get_by_text("SOFTWARE STOP LATCHED").first.wait_for(timeout=30_000)  # the robot's stop is timed above
    assert not pilot.get_by_label("Drive enabled").is_checked(), "STOP must untick drive"
    # Reset is explicit, and nothing restarts by itself.
    pilot.get_by_role("button", name="Release stop", exact=True).click()
    wait_until(lambda: not robot.status.estop, 3, "status estop false after reset")
    time.sleep(0.5)
    assert robot.speed() < 0.01


def test_a_second_browser_cannot_drive(browser, demo, pilot, robot):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    observer = open_console(browser, demo[0])
    try:
        assert observer.get_by_role("button", name="Take control", exact=True).is_disabled()
        assert observer.get_by_label("Drive enabled").is_disabled()
        assert observer.get_by_label("vx (m/s)").is_disabled()
        observer.get_by_text("OBSERVER", exact=False).first.wait_for(timeout=30_000)
        x0 = robot.pose()[0]
        # A tampered browser that re-enables its controls still cannot drive: the server checks
        # the pilot lock on every command.
        for target in (observer.get_by_role("button", name="Take control", exact=True),
                       observer.get_by_label("Drive enabled"), observer.get_by_label("vx (m/s)"),
                       observer.get_by_role("button", name="Hold to drive", exact=True)):
            target.evaluate("e => { e.disabled = false; e.removeAttribute('disabled'); "
                            "e.removeAttribute('data-disabled'); }")
        for target in (observer.get_by_label("Drive enabled"),
                       observer.get_by_role("button", name="Hold to drive", exact=True),
                       observer.get_by_role("button", name="Take control", exact=True)):
            try:
                target.click(force=True, timeout=2_000)
            except PlaywrightTimeout:
                pass  # the browser would not even send it
        time.sleep(1.5)
        assert abs(robot.pose()[0] - x0) < 0.005, "an observer moved the robot"
        assert pilot.get_by_role("button", name="Release control", exact=True).is_visible()
    finally:
        observer.context.close()


def test_the_pilot_closing_the_browser_stops_the_robot(pilot, robot):
    set_drive(pilot, 0.2, True)
    try:
        wait_until(lambda: robot.speed() > 0.05, 10, "the robot driving")
    except AssertionError:
        st = robot.status
        raise AssertionError(f"not driving: mode {st.mode}, last {st.last_command} {st.last_outcome}, "
                             f"checked {pilot.get_by_label('Drive enabled').is_checked()}, "
                             f"vx {pilot.get_by_label('vx (m/s)').input_value()}") from None
    pilot.context.close()
    wait_until(lambda: robot.speed() < 0.01, 3, "the robot to stop when its pilot's browser closed")
