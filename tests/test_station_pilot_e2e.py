"""End to end, the pilot's console: `mirrax demo` in a subprocess, real headless Chromium, and an
independent Zenoh client on the demo's bus that checks what the robot did.

Keys held in the 3D view drive and their release stops; a (fake) browser gamepad drives only with
its deadman held; a GUI value beyond its range is clamped on the station; robot text runs no
script; and a frozen browser (SIGSTOP of every Chromium process) stops the robot within 1 s,
whether a key was held or the drive latched. The robot's moves alternate forward and back so
that it never reaches a wall (a collision would stop it and fake a pass).
"""

from __future__ import annotations

import math
import signal
import time

import pytest
from e2e import (
    CHROMIUM_ARGS,
    INPUT_FRAME,
    TaggedBrowser,
    mirrax_serving,
    open_console,
    set_drive,
    take_control,
    wait_until,
)
from waiting import until

from groundstation.presets import DRIVE_LIMITS
from robot_agent.wire import messages as m
from robot_agent.wire.session import free_tcp_port

pytestmark = pytest.mark.timeout(180)

XSS = '<img src=x onerror="window.__pwned=1">'
FREEZE_TO_STOP_S = 1.0
RELEASE_TO_STOP_S = 0.5
PAD_RELEASE_TO_STOP_S = 1.0
# The browser's Gamepad API, faked in every frame: the pad is whatever the test puts in window.top.__fakePad.
FAKE_GAMEPAD = """
Object.defineProperty(Navigator.prototype, "getGamepads", {configurable: true, value: function () {
  let pad = null;
  try { pad = window.top.__fakePad || null; } catch (e) {}
  return pad ? [pad] : [];
}});
"""


def fake_pad(axes=(0.0, 0.0, 0.0, 0.0), deadman=False, stop=False) -> dict:
    buttons = [{"pressed": False, "value": 0.0} for _ in range(17)]
    buttons[4] = {"pressed": deadman, "value": float(deadman)}
    buttons[1] = {"pressed": stop, "value": float(stop)}
    return {"id": "Fake DualShock 4 (STANDARD GAMEPAD)", "connected": True, "mapping": "standard",
            "index": 0, "timestamp": 0, "axes": list(axes), "buttons": buttons}


@pytest.fixture(scope="module")
def demo():
    """The demo with the browser gamepad on (the other e2e module runs it with --no-gamepad)."""
    web_port, zenoh_port = free_tcp_port(), free_tcp_port()
    with mirrax_serving("demo", "--port", str(web_port), "--zenoh-port", str(zenoh_port), "--no-record") as demo:
        yield demo.url, f"tcp/127.0.0.1:{zenoh_port}", demo.stderr


def retire(page) -> None:
    """The shared pilot gives up control and closes (one browser fewer on a busy machine)."""
    if page.is_closed():
        return
    page.get_by_role("button", name="Release control", exact=True).click(timeout=60_000)
    page.get_by_role("button", name="Take control", exact=True).wait_for(timeout=30_000)
    page.context.close()


def heading_travel(robot, pose0) -> float:
    x, y, _ = robot.pose()
    return (x - pose0[0]) * math.cos(pose0[2]) + (y - pose0[1]) * math.sin(pose0[2])


def no_collision(robot) -> bool:
    return not any("collision" in f for f in robot.status.faults)


def wait_driving(robot, demo, what: str, above: float = 0.1, timeout: float = 10.0) -> None:
    """Wait for the robot to move; on a timeout, say what the robot and the station said."""
    try:
        wait_until(lambda: robot.speed() > above, timeout, what)
    except AssertionError as exc:
        st = robot.status
        raise AssertionError(f"{exc}; robot mode {st.mode}, estop {st.estop}, last {st.last_command} "
                             f"{st.last_outcome!r}, faults {st.faults}; station log: "
                             f"{''.join(demo[2])[-1500:]}") from None


def time_to_stop(robot, since: float, timeout: float = 10.0) -> float:
    wait_until(lambda: robot.speed() < 0.01, timeout, "the robot to stop")
    return time.monotonic() - since


@pytest.fixture(scope="module")
def pilot(playwright, chromium, demo, robot):
    browser = playwright.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
    page = open_console(browser, demo[0], FAKE_GAMEPAD)
    take_control(page)
    yield page
    browser.close()


def test_w_held_drives_forward_and_its_release_stops_the_robot(pilot, robot):
    pose0 = robot.pose()
    pilot.keyboard.down("w")
    pressed = time.monotonic()
    try:
        wait_until(lambda: robot.speed() > 0.05, 5, "the robot to move while W is held")
        time.sleep(max(0.0, 1.5 - (time.monotonic() - pressed)))  # W is held for 1.5 s: the test's premise
    finally:
        pilot.keyboard.up("w")
    released = time.monotonic()
    stop_s = time_to_stop(robot, released)
    travel = heading_travel(robot, pose0)
    print(f"\nW held 1.5 s: {travel:.3f} m forward; stopped {stop_s:.3f} s after the release")
    assert travel > 0.15, f"W held 1.5 s moved the robot {travel:.3f} m forward only"
    assert stop_s < RELEASE_TO_STOP_S, f"stopped {stop_s:.2f} s after W's release"
    assert no_collision(robot)


def test_the_browser_gamepad_drives_only_with_its_deadman(pilot, robot):
    frame = pilot.frame_locator(INPUT_FRAME)
    stick = (0.0, -1.0, 0.0, 0.0)  # left stick pushed forward (the standard mapping's y is down)
    pilot.evaluate("pad => { window.__fakePad = pad; }", fake_pad(axes=stick))
    frame.get_by_text("Fake DualShock", exact=False).first.wait_for(timeout=10_000)
    assert not until(lambda: robot.speed() > 0.02, 1.0), "the stick moved the robot without the deadman"
    pose0 = robot.pose()
    pilot.evaluate("pad => { window.__fakePad = pad; }", fake_pad(axes=stick, deadman=True))
    wait_until(lambda: robot.speed() > 0.05 and heading_travel(robot, pose0) > 0.05, 10,
               "the robot to drive forward with the deadman held and the stick forward")
    pilot.evaluate("pad => { window.__fakePad = pad; }", fake_pad(axes=stick, deadman=False))
    released = time.monotonic()
    stop_s = time_to_stop(robot, released)
    print(f"\ngamepad: deadman released, stopped in {stop_s:.3f} s")
    assert stop_s < PAD_RELEASE_TO_STOP_S  # the page polls the pad every 50 ms, on a busy main thread
    pilot.evaluate("() => { window.__fakePad = null; }")
    frame.get_by_text("gamepad: none", exact=False).first.wait_for(timeout=10_000)


def type_into(box, text: str) -> None:
    """As a person types: the browser sends each partial value (-1, -10, -100) as it goes."""
    box.click()
    box.press("Control+a")
    box.press_sequentially(text)
    box.press("Enter")


def shown(box) -> float:
    return float(box.input_value() or "nan")


def odom_twist(robot) -> tuple[float, float, float]:
    with robot.lock:
        return m.odometry_to_twist(robot.odom)


def test_gui_values_beyond_their_ranges_are_clamped_by_the_station(pilot, robot, demo):
    """viser does not clamp: the station does, so the robot gets at most the controls' maxima: vx
    -100 m/s (at the default scale 0.5) backs it up at 0.25 m/s, then 10000 deg/s at scale 10
    turns it on the spot at 60 deg/s (a turn keeps it clear of the walls)."""
    pilot.get_by_role("tab", name="Drive").click()
    scale_box = pilot.get_by_text("Speed scale", exact=True).locator(
        "xpath=ancestor::div[.//input[contains(@class,'NumberInput-input')]][1]").locator(
        "input.mantine-NumberInput-input")
    checkbox = pilot.get_by_label("Drive enabled")
    wz_box, vx_box = pilot.get_by_label("yaw rate (deg/s)"), pilot.get_by_label("vx (m/s)")
    top_yaw = math.radians(DRIVE_LIMITS.max_yaw_rate_deg)
    for scale_text, scale, box, value_text, clamped, limit, what in (
            (None, 0.5, vx_box, "-100", -DRIVE_LIMITS.max_linear, DRIVE_LIMITS.max_linear * 0.5, "vx"),
            ("10", 1.0, wz_box, "10000", DRIVE_LIMITS.max_yaw_rate_deg, top_yaw, "yaw rate")):
        if scale_text is not None:
            type_into(scale_box, scale_text)
        type_into(box, value_text)
        wait_until(lambda scale=scale: shown(scale_box) == scale, 20, f"the speed scale at {scale}")
        wait_until(lambda box=box, clamped=clamped: shown(box) == clamped, 20, f"{what} put back in its range")
        checkbox.click()
        try:
            wait_driving(robot, demo, f"the robot to move with {what} clamped", above=0.01, timeout=20)
            seen = []

            def up_to_speed(what=what, limit=limit, seen=seen) -> bool:  # watched until well under way
                vx, vy, wz = odom_twist(robot)
                seen.append(abs(wz) if what == "yaw rate" else math.hypot(vx, vy))
                return len(seen) >= 8 and max(seen) > limit * 0.5

            until(up_to_speed, 15.0, step=0.05)
        finally:
            if checkbox.is_checked():
                checkbox.click()
        print(f"\n{what}: typed {value_text} at scale {scale_text}; the robot moved at most {max(seen):.3f} "
              f"(limit {limit:.3f})")
        assert max(seen) < limit * 1.05 + 0.005, f"{what} beyond the control's range: {max(seen):.3f} > {limit:.3f}"
        assert max(seen) > limit * 0.5, f"{what}: the robot hardly moved ({max(seen):.3f}), the test proves nothing"
        wait_until(lambda: robot.speed() < 0.01, 20, "the robot to stop when the drive is unticked")
        type_into(box, "0")
    refused = [o for o in robot.outcomes("cmd_vel") if o.startswith("refused")]
    assert refused == [], f"the robot was sent a twist it refused: {refused[:3]}"
    assert no_collision(robot)
    type_into(scale_box, "0.5")


def test_robot_text_runs_no_script_in_the_station(pilot, robot):
    """The agent echoes a bad command's value in its refusal (last_outcome): text a robot-side
    attacker controls, shown in the status lines and a notification of every browser."""
    msg = m.mode_command()
    msg.pose_source = XSS
    robot.bus.wait_matched("cmd_mode", 5.0)
    robot.bus.publish("cmd_mode", msg)
    wait_until(lambda: any("onerror" in o for o in robot.outcomes("cmd_mode")), 10, "the agent's refusal echo")
    pilot.get_by_text('<img src=x onerror="window.__pwned=1">', exact=False).first.wait_for(timeout=10_000)
    assert pilot.evaluate("() => window.__pwned") is None
    assert pilot.locator("img[src=x]").count() == 0


def test_a_frozen_browser_holding_w_stops_the_robot_within_1_s(pilot, playwright, chromium, demo, robot):
    retire(pilot)
    browser = TaggedBrowser(playwright, chromium)
    try:
        page = open_console(browser.browser, demo[0], FAKE_GAMEPAD)
        take_control(page)
        page.keyboard.down("w")
        wait_driving(robot, demo, "the robot driving with W held")
        frozen = browser.signal_all(signal.SIGSTOP)
        t_freeze = time.monotonic()
        stop_s = time_to_stop(robot, t_freeze)
        print(f"\nfreeze-to-stop, W held: {stop_s:.3f} s ({len(frozen)} Chromium processes stopped)")
        assert stop_s < FREEZE_TO_STOP_S, f"the robot stopped {stop_s:.2f} s after the browser froze"
        assert no_collision(robot)
        browser.signal_all(signal.SIGCONT)
        # W is still down in the thawed browser: its heartbeat is back, but nothing restarts by itself.
        assert not until(lambda: robot.speed() > 0.02, 1.5), "the robot drove again after the browser thawed"
        page.keyboard.up("w")
    finally:
        browser.close()


def test_a_frozen_browser_with_the_drive_latched_stops_the_robot_within_1_s(pilot, playwright, chromium, demo,
                                                                            robot):
    retire(pilot)
    browser = TaggedBrowser(playwright, chromium)
    try:
        page = open_console(browser.browser, demo[0], FAKE_GAMEPAD)
        take_control(page)
        set_drive(page, -0.2, True)  # back, the way the last test came: 0.1 m/s at the speed scale 0.5
        wait_driving(robot, demo, "the robot driving with the drive latched", above=0.05)
        frozen = browser.signal_all(signal.SIGSTOP)
        t_freeze = time.monotonic()
        stop_s = time_to_stop(robot, t_freeze)
        print(f"\nfreeze-to-stop, drive latched: {stop_s:.3f} s ({len(frozen)} Chromium processes stopped)")
        assert stop_s < FREEZE_TO_STOP_S, f"the robot stopped {stop_s:.2f} s after the browser froze"
        assert no_collision(robot)
        browser.signal_all(signal.SIGCONT)
        wait_until(lambda: not page.get_by_label("Drive enabled").is_checked(), 15,
                   "the latched drive unticked once the browser thawed")
        assert not until(lambda: robot.speed() > 0.02, 1.0), "the latched drive came back by itself"
    finally:
        browser.close()
