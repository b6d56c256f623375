"""End to end, the paper's mission flown from the browser alone: `mirrax demo` in a subprocess, a
real headless Chromium as the pilot, and an independent Zenoh client on the demo's bus that checks
what the robot did.

In file order, from the demo's start pose: every leg preset after every other reaches its angles;
"Transit port" takes the robot through the 150 mm port into the cell and opens it to U; a stop
and scan sweeps the pan; the pilot turns the robot round with the keyboard and "Transit port"
brings it back out.
"""

from __future__ import annotations

import math
import time

import pytest
from e2e import CHROMIUM_ARGS, mirrax_serving, open_console, take_control, wait_until
from port_scenes import wholly_before_the_wall, wholly_in_the_cell

from groundstation.panel import TRANSIT_START, TRANSIT_STOP
from groundstation.presets import LEG_PRESETS
from robot_agent.wire.session import free_tcp_port

pytestmark = pytest.mark.timeout(600)

DEG = math.pi / 180
LEG_TOLERANCE = 1.5 * DEG
# Every ordered pair of the five presets once (20 changes), from the start's U and back to it.
PRESET_TOUR = ("U", "Trapezoid", "Z", "L (port)", "Straight", "U", "Z", "Straight", "Trapezoid", "L (port)", "U",
               "L (port)", "Z", "U", "Straight", "L (port)", "Trapezoid", "Straight", "Z", "Trapezoid", "U")
TRANSIT_STEPS = ["find", "align", "fold", "approach", "straighten", "pass", "open", "done"]
# Simulated transit takes about 40 s; the demo's clock runs slower than real time while Chromium renders.
TRANSIT_TIMEOUT_S = 240.0


@pytest.fixture(scope="module")
def demo():
    web_port, zenoh_port = free_tcp_port(), free_tcp_port()
    with mirrax_serving("demo", "--port", str(web_port), "--zenoh-port", str(zenoh_port), "--no-record",
                        "--no-gamepad") as demo:
        yield demo.url, f"tcp/127.0.0.1:{zenoh_port}", demo.stderr


@pytest.fixture(scope="module")
def pilot(playwright, chromium, demo, robot):
    browser = playwright.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
    page = open_console(browser, demo[0])
    take_control(page)
    yield page
    browser.close()


def robot_x(robot) -> list[float]:
    """[p_x, p_y, theta, phi_1, phi_2] as the robot reports it."""
    return [*robot.pose(), robot.leg("leg_1"), robot.leg("leg_2")]


def no_collision(robot) -> bool:
    return not any("collision" in f for f in robot.status.faults)


def legs_at(robot, phi1: float, phi2: float) -> bool:
    return abs(robot.leg("leg_1") - phi1) < LEG_TOLERANCE and abs(robot.leg("leg_2") - phi2) < LEG_TOLERANCE


def test_the_tour_covers_every_ordered_pair_of_presets():
    labels = [p.label for p in LEG_PRESETS]
    pairs = set(zip(PRESET_TOUR, PRESET_TOUR[1:], strict=False))
    assert pairs == {(a, b) for a in labels for b in labels if a != b}
    assert len(PRESET_TOUR) - 1 == len(pairs)


def test_every_preset_after_every_other_reaches_its_angles(pilot, robot):
    by_label = {p.label: p for p in LEG_PRESETS}
    assert legs_at(robot, 0.0, 0.0), "the demo starts at U"
    pilot.get_by_role("tab", name="Legs").click()
    took = []
    for before, label in zip(PRESET_TOUR, PRESET_TOUR[1:], strict=False):
        p = by_label[label]
        pilot.get_by_role("button", name=label, exact=True).click()
        # The preview shows the whole target at once: both legs, never one of them and the old other.
        pilot.get_by_text(f"Target ({p.phi1_deg:.0f}°, {p.phi2_deg:.0f}°)", exact=False).first.wait_for(
            timeout=10_000)
        robot.wait_mode("idle")
        t0 = time.monotonic()
        pilot.get_by_role("button", name="Apply legs", exact=True).click()
        try:
            wait_until(lambda p=p: legs_at(robot, p.phi1_deg * DEG, p.phi2_deg * DEG), 30,
                       f"the legs at {label} after {before}")
        except AssertionError as exc:
            raise AssertionError(f"{exc}: legs ({robot.leg('leg_1') / DEG:.1f}, {robot.leg('leg_2') / DEG:.1f}) "
                                 f"deg, cmd_legs {robot.outcomes('cmd_legs')[-3:]}") from None
        took.append(time.monotonic() - t0)
        assert no_collision(robot), robot.status.faults
    print(f"\n{len(took)} preset changes, each applied in {min(took):.1f}-{max(took):.1f} s")


def fly_transit(pilot, robot) -> tuple[list[str], str, float]:
    """Press "Transit port" and wait for the assist to end: its steps, its last word, the wall time."""
    pilot.get_by_role("tab", name="Drive").click()
    robot.wait_mode("idle")
    seen_before = robot.status_count
    t0 = time.monotonic()
    pilot.get_by_role("button", name=TRANSIT_START, exact=True).click()
    pilot.get_by_role("button", name=TRANSIT_STOP, exact=True).wait_for(timeout=20_000)  # the button ends it now
    pilot.get_by_text("transit_port ▶", exact=False).first.wait_for(timeout=10_000)  # the step, in the status lines
    wait_until(lambda: not robot.status.assist_active, TRANSIT_TIMEOUT_S, "the transit to end")
    wall_s = time.monotonic() - t0
    statuses = robot.statuses_since(seen_before)  # a long module fills the deque: count, not index
    # from the first status of this transit on (the ones before may still tell of the last one)
    statuses = statuses[next((i for i, st in enumerate(statuses) if st.assist_active), len(statuses)):]
    steps: list[str] = []
    for st in statuses:
        step = st.assist_step.split(":")[0]
        if st.assist and (not steps or steps[-1] != step):
            steps.append(step)
    last = robot.status.assist_step
    if not last.startswith("done"):  # what the robot said on the way, for the failure's message
        said = [st.assist_step for st in statuses if st.assist]
        last += " <- " + " <- ".join(reversed(said[-12:-1]))
    pilot.get_by_text(last[:30], exact=False).first.wait_for(timeout=10_000)  # how it ended, shown
    pilot.get_by_role("button", name=TRANSIT_START, exact=True).wait_for(timeout=10_000)
    return steps, last, wall_s


def test_transit_port_from_the_start_pose_ends_inside_the_cell_at_u(pilot, robot, desc):
    assert wholly_before_the_wall(desc, robot_x(robot))
    steps, last, wall_s = fly_transit(pilot, robot)
    print(f"\ntransit port into the cell: {wall_s:.1f} s wall clock ({last})")
    assert last.startswith("done"), last
    assert steps == TRANSIT_STEPS, steps
    wait_until(lambda: legs_at(robot, 0.0, 0.0), 10, "the legs at U")
    assert wholly_in_the_cell(desc, robot_x(robot)), robot_x(robot)
    assert no_collision(robot), robot.status.faults


def test_stop_and_scan_inside_the_cell_sweeps_the_pan(pilot, robot):
    robot.wait_mode("idle")
    wait_until(lambda: robot.speed() < 0.01, 10, "the robot to stand still")
    pilot.get_by_role("tab", name="Arm").click()
    pilot.get_by_role("button", name="Stop and scan", exact=True).click()
    wait_until(lambda: "accepted" in robot.outcomes("cmd_scan")[-1:], 10, "cmd_scan accepted")
    # the default sweep, -90 to 90 deg: the pan reaches both ends
    wait_until(lambda: robot.leg("pan") < -85 * DEG, 30, "the pan at the sweep's start")
    wait_until(lambda: robot.leg("pan") > 85 * DEG, 60, "the pan at the sweep's end")
    assert robot.speed() < 0.01, "the base moved during a stop and scan"


def pan_at_rest(robot) -> bool:
    """The pan unit has stopped (the sweep is over: until then the robot refuses to drive)."""
    before = robot.leg("pan")
    time.sleep(0.3)
    return abs(robot.leg("pan") - before) < 0.1 * DEG


def test_turned_round_with_the_keyboard_transit_port_brings_the_robot_back_out(pilot, robot, desc):
    wait_until(lambda: pan_at_rest(robot) and robot.status.mode == "idle", 60, "the sweep to end")
    pilot.keyboard.down("q")  # yaw left, held
    try:
        wait_until(lambda: abs(math.remainder(robot.pose()[2] - math.pi, math.tau)) < 8 * DEG, 60,
                   "the robot turned round (facing the port from inside)")
    except AssertionError as exc:
        raise AssertionError(f"{exc}: yaw {math.degrees(robot.pose()[2]):.1f} deg, mode {robot.status.mode}, "
                             f"cmd_vel {robot.outcomes('cmd_vel')[-3:]}, faults {robot.status.faults}") from None
    finally:
        pilot.keyboard.up("q")
    wait_until(lambda: robot.speed() < 0.01, 5, "the robot to stop once Q is released")
    assert no_collision(robot), robot.status.faults
    steps, last, wall_s = fly_transit(pilot, robot)
    print(f"\ntransit port back out: {wall_s:.1f} s wall clock ({last})")
    assert last.startswith("done"), last
    assert steps == TRANSIT_STEPS, steps
    assert wholly_before_the_wall(desc, robot_x(robot)), robot_x(robot)
    assert no_collision(robot), robot.status.faults
