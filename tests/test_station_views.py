"""Per-browser views (groundstation.views): chase and top-down follow the robot, free is left alone,
each browser its own; and, in a real Chromium on one station, two browsers whose cameras do so
(read on the station from each client's camera as its browser reports it)."""

from __future__ import annotations

import argparse
import contextlib
import math
import threading
import time
from collections.abc import Iterator
from urllib.parse import urlsplit

import numpy as np
import pytest
from browser_scene import WireTap, decode_frames, map_mismatch
from e2e import CHROMIUM, CHROMIUM_ARGS, wait_drawn, wait_until

from groundstation.views import (
    CHASE_BACK_M,
    CUT_ABOVE_Z_M,
    FOLLOW_HZ,
    NEAR_DEFAULT_M,
    TOP_DOWN_HEIGHT_M,
    ViewController,
    chase_camera,
    top_down_camera,
)
from mirrax.commands.agent import build_agent
from mirrax.commands.station import start_station
from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port


class FakeCamera:
    """The part of viser's CameraHandle the controller uses; counts the poses it is sent."""

    def __init__(self) -> None:
        self._position = (-5.0, -5.0, 3.0)
        self.look_at = (0.0, 0.0, 0.0)
        self.near = NEAR_DEFAULT_M
        self.update_timestamp = 1.0  # the browser has reported its camera
        self.pushes = 0

    @property
    def position(self) -> tuple[float, float, float]:
        return self._position

    @position.setter
    def position(self, p: tuple[float, float, float]) -> None:
        self._position = p
        self.pushes += 1


class FakeClient:
    def __init__(self, client_id: int) -> None:
        self.client_id = client_id
        self.camera = FakeCamera()

    @contextlib.contextmanager
    def atomic(self) -> Iterator[None]:
        yield


def drive(views: ViewController, start: tuple[float, float, float], v: float, wz: float, seconds: float,
          t0: float = 0.0) -> tuple[tuple[float, float, float], float]:
    """The robot driving at (v, wz) for ``seconds``, the controller updated at 25 Hz as the render loop does."""
    x, y, th = start
    t, dt = t0, 0.04
    for _ in range(int(round(seconds / dt))):
        x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + wz * dt
        t += dt
        views.update((x, y, th), 0.3, t)
    return (x, y, th), t


def test_chase_is_behind_and_above_and_its_near_plane_spares_the_robot():
    cam = chase_camera((1.0, 2.0, math.pi / 2), rear_extent_m=0.3)
    assert cam.position[0] == pytest.approx(1.0) and cam.position[1] == pytest.approx(2.0 - CHASE_BACK_M)
    assert cam.position[2] > 1.0 and cam.look_at[1] > 2.0
    view = np.subtract(cam.look_at, cam.position)
    view /= np.linalg.norm(view)
    # every corner of the robot's box (0.3 m behind, 0.35 m high) is beyond the near plane
    for dy in (-0.3, 0.3):
        for dz in (0.0, 0.35):
            depth = float(np.dot(np.subtract((1.0, 2.0 + dy, dz), cam.position), view))
            assert depth > cam.near, (dy, dz, depth, cam.near)
    # and a wall 0.6 m behind the robot's rear is cut away
    wall = float(np.dot(np.subtract((1.0, 2.0 - 0.3 - 0.6, 0.35), cam.position), view))
    assert wall < cam.near


def test_top_down_is_above_the_robot_and_cuts_the_ceiling():
    cam = top_down_camera((3.0, -1.0, 1.0))
    assert cam.position[:2] == pytest.approx((3.0, -1.0), abs=0.02) and cam.position[2] == TOP_DOWN_HEIGHT_M
    assert cam.look_at == (3.0, -1.0, 0.0)
    assert cam.near == pytest.approx(TOP_DOWN_HEIGHT_M - CUT_ABOVE_Z_M)


def test_chase_follows_smoothly_free_is_left_alone_and_each_browser_is_its_own():
    views = ViewController()
    chaser, free, overhead = FakeClient(1), FakeClient(2), FakeClient(3)
    for c in (chaser, free, overhead):
        views.add(c)
    views.set_mode(free, "free")
    views.set_mode(overhead, "top-down")
    assert (views.mode(1), views.mode(2), views.mode(3)) == ("chase", "free", "top-down")
    free_before = (free.camera.position, free.camera.look_at, free.camera.near)
    start = (-1.75, 0.0, 0.0)
    views.update(start, 0.3, 0.0)
    assert chaser.camera.position == pytest.approx(chase_camera(start, 0.3).position)  # jumps there first
    pose, t = drive(views, start, 0.2, 0.0, 3.0)
    # smooth: behind the target by about v * tau, never a jump
    target = chase_camera(pose, 0.3).position
    lag = target[0] - chaser.camera.position[0]
    assert 0.02 < lag < 0.2, lag
    assert chaser.camera.pushes <= FOLLOW_HZ * 3.0 + 2  # at most FOLLOW_HZ
    _, t = drive(views, pose, 0.0, 0.0, 3.0, t)  # stopped: the camera settles on the target
    assert chaser.camera.position == pytest.approx(target, abs=0.005)
    assert overhead.camera.position[:2] == pytest.approx(top_down_camera(pose).position[:2], abs=0.005)
    assert overhead.camera.near == pytest.approx(TOP_DOWN_HEIGHT_M - CUT_ABOVE_Z_M)
    assert (free.camera.position, free.camera.look_at, free.camera.near) == free_before
    assert free.camera.pushes == 0
    # standing still: no more pushes, so the user may orbit until the robot moves again
    pushes = chaser.camera.pushes
    drive(views, pose, 0.0, 0.0, 2.0, t)
    assert chaser.camera.pushes == pushes


def test_the_chase_cut_follows_the_legs_of_a_robot_standing_still():
    views = ViewController()
    c = FakeClient(1)
    views.add(c)
    pose = (0.0, 0.0, 0.0)
    views.update(pose, 0.277, 0.0)  # U: the rear 0.28 m behind the centre
    near_u = c.camera.near
    views.update(pose, 0.647, 1.0)  # the trapezoid reaches 0.65 m back: the cut moves back with it
    assert c.camera.near == pytest.approx(chase_camera(pose, 0.647).near)
    assert c.camera.near < near_u - 0.3


def test_chase_turns_with_the_robot_the_short_way_round():
    views = ViewController()
    c = FakeClient(1)
    views.add(c)
    start = (0.0, 0.0, math.radians(170))
    views.update(start, 0.3, 0.0)
    pose, t = drive(views, start, 0.0, math.radians(40), 1.0)  # through +-180 deg
    drive(views, pose, 0.0, 0.0, 3.0, t)
    assert c.camera.position == pytest.approx(chase_camera(pose, 0.3).position, abs=0.01)


def test_going_free_restores_the_near_plane_and_unknown_modes_are_refused():
    views = ViewController()
    c = FakeClient(1)
    views.add(c)
    views.set_mode(c, "top-down")
    views.update((0.0, 0.0, 0.0), 0.3, 0.0)
    assert c.camera.near > 1.0
    views.set_mode(c, "free")
    assert c.camera.near == NEAR_DEFAULT_M
    with pytest.raises(ValueError):
        views.set_mode(c, "orbit")  # type: ignore[arg-type]
    views.forget(1)
    assert views.mode(1) == "chase"  # a browser it does not know: the default


# -- two real browsers on one station ---------------------------------------------------------------


@pytest.fixture(scope="module")
def station():
    """The simulated agent and the station in this process (as the bench does), so that each
    client's camera can be read on the station; every websocket frame to the browsers recorded."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    wire = Bus.open(ZenohOptions.agent(listen=[endpoint]), "mirrax")
    # The cameras follow the pose: with exact wheels (no slip, no noise) odometry is the truth, and
    # scan matching's millimetre corrections, a step back now and then, are the localization tests'.
    agent = build_agent(argparse.Namespace(sim=True, servos=None, world=None, description=None, time_scale=1.0,
                                           slip=0.0, odometry_noise=0.0, seed=0, pose_source="odometry", rate=None),
                        wire)
    agent.start()
    args = argparse.Namespace(host="127.0.0.1", port=free_tcp_port(), voxel_size=0.02, max_voxels=5_000_000,
                              no_gamepad=True, ns="mirrax", no_record=True)
    link, app, _ = start_station(args, ZenohOptions.tool(connect=[endpoint]), agent.desc)
    tool = Bus.open(ZenohOptions.tool(connect=[endpoint]), "mirrax")
    stopped = []
    try:
        with WireTap(urlsplit(app.url).port) as tap:
            yield app, link, tool, tap, agent, stopped
    finally:
        tool.close()
        app.close()
        link.close()
        if not stopped:
            agent.stop()
        wire.close()


class Browser:
    """One page on the station, its viser client, and the camera positions its browser reported."""

    def __init__(self, page, client) -> None:
        self.page, self.client = page, client
        self.lock = threading.Lock()
        self.reports: list[tuple[float, np.ndarray]] = []
        client.camera.on_update(lambda cam: self._report(time.monotonic(), np.array(cam.position)))

    def _report(self, t: float, position: np.ndarray) -> None:
        with self.lock:
            self.reports.append((t, position))

    def camera(self) -> np.ndarray:
        """Where the browser last said its camera is (on the station: ``client.camera.position``)."""
        with self.lock:
            return self.reports[-1][1] if self.reports else np.array(self.client.camera.position)

    def reported_since(self, t0: float) -> list[np.ndarray]:
        with self.lock:
            return [p for t, p in self.reports if t >= t0]

    def choose(self, label: str, option: str) -> None:
        self.page.bring_to_front()  # a background page's timers are throttled
        wait_drawn(self.page)
        self.page.get_by_role("combobox", name=label).click(timeout=60_000)
        self.page.get_by_role("option", name=option, exact=True).click(timeout=60_000)


@pytest.fixture(scope="module")
def browsers(station):
    if not CHROMIUM.exists():
        pytest.skip("chromium is not installed")
    from playwright.sync_api import sync_playwright

    app = station[0]
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        out = []
        try:
            for i in range(2):  # one after the other: the order they connect is the order of the tap's frames
                # small pages: two of them render in software on this machine
                page = chromium.new_context(viewport={"width": 960, "height": 600}).new_page()
                page.goto(app.url)
                page.get_by_text("connected", exact=False).first.wait_for(timeout=60_000)
                wait_drawn(page)
                scenes = wait_until(lambda i=i: len(app.scene_view.client_scenes()) == i + 1
                                    and app.scene_view.client_scenes(), 30, f"browser {i + 1} on the station")
                out.append(Browser(page, scenes[i].client))
            yield out
        finally:
            chromium.close()


def drive_forward(tool, speed: float, seconds: float) -> None:
    """cmd_vel straight to the robot at 20 Hz (its watchdog wants one within 0.3 s), then a stop."""
    tool.wait_matched("cmd_vel")
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        tool.publish("cmd_vel", m.twist(speed, 0.0, 0.0))
        time.sleep(0.05)
    tool.publish("cmd_vel", m.twist(0.0, 0.0, 0.0))


@pytest.mark.timeout(240)
def test_chase_follows_the_robot_in_one_browser_while_free_stays_put_in_the_other(station, browsers):
    app, link, tool = station[:3]
    chaser, free = browsers
    views = app.scene_view.views
    free.choose("Camera", "Free")
    wait_until(lambda: views.mode(free.client.client_id) == "free", 10, "the second browser in free mode")
    assert views.mode(chaser.client.client_id) == "chase"
    pose0 = wait_until(lambda: link.snapshot().pose, 20, "the robot's pose")

    def at_chase(pose) -> bool:
        got = chaser.camera()
        want = chase_camera(pose, app.scene_view.rear_extent_m).position
        return float(np.abs(got - want).max()) < 0.03

    wait_until(lambda: at_chase(link.snapshot().pose), 30, "the first browser's camera behind the robot")
    free_before, chaser_before = free.camera().copy(), chaser.camera().copy()
    chaser.page.bring_to_front()  # the one being watched (a background page reports its camera seldom)
    t_drive = time.monotonic()
    drive_forward(tool, 0.2, 2.5)
    wait_until(lambda: (p := link.snapshot().pose) is not None and p[0] > pose0[0] + 0.3, 20,
               "the robot to move forward")
    def settled_pose():
        pose = link.snapshot().pose
        return pose if at_chase(pose) else None

    moved = wait_until(settled_pose, 30, "the first browser's camera to settle behind the robot where it stopped")
    travelled = moved[0] - pose0[0]
    assert chaser.camera()[0] - chaser_before[0] == pytest.approx(travelled, abs=0.05)
    # it tracked the robot on the way (reported by the browser, several times), not one jump at the end
    along = [p[0] for p in chaser.reported_since(t_drive)]
    assert len({round(x, 2) for x in along}) >= 3, along
    assert all(b >= a - 0.005 for a, b in zip(along, along[1:])), "the chase camera went backwards"
    # the free browser's camera did not move at all
    for p in [free_before, *free.reported_since(t_drive)]:
        assert float(np.abs(p - free_before).max()) < 1e-3, (p, free_before)

    # the free browser goes top-down: above the robot, cut above CUT_ABOVE_Z_M; then "Centre on robot" in free
    free.choose("Camera", "Top-down")
    want = np.array(top_down_camera(moved).position)
    wait_until(lambda: float(np.abs(free.camera() - want).max()) < 0.03, 30,
               "the second browser's camera above the robot")
    assert free.client.camera.near == pytest.approx(TOP_DOWN_HEIGHT_M - CUT_ABOVE_Z_M, abs=0.01)
    assert views.mode(chaser.client.client_id) == "chase"


@pytest.mark.timeout(120)
def test_colouring_point_size_and_layers_are_each_browsers_own(station, browsers):
    app = station[0]
    first, second = browsers
    own = {b: app.scene_view.client_scene(b.client) for b in browsers}
    first.choose("Colour map by", "Gamma")
    wait_until(lambda: own[first].style.colour_by == "gamma", 10, "the first browser colouring by gamma")
    # the slider, two steps of 5 mm up with the arrow key (typed digits pass through values out of its range)
    row = first.page.locator(".mantine-Flex-root", has=first.page.get_by_text("Point size (m)", exact=True))
    thumb = row.get_by_role("slider").first
    thumb.focus()
    for _ in range(2):
        thumb.press("ArrowRight")
    wait_until(lambda: own[first].style.point_size == pytest.approx(0.03), 10, "the first browser's point size")
    first.page.get_by_label("Map", exact=True).uncheck()
    wait_until(lambda: not own[first].layers["map"].visible, 10, "the first browser's map hidden")
    assert own[second].style.colour_by == "height"
    assert own[second].style.point_size == pytest.approx(0.02)
    sizes = {piece.point_size for held in own[second].map.held.values() for piece in held.pieces}
    assert sizes and all(abs(size - 0.02) < 1e-9 for size in sizes), sizes
    assert own[second].layers["map"].visible and own[second].layers["scans"].visible
    first.page.get_by_label("Map", exact=True).check()
    wait_until(lambda: own[first].layers["map"].visible, 10, "the first browser's map shown again")


@pytest.mark.timeout(180)
def test_what_each_browser_was_sent_is_the_map(station, browsers):
    """Run last: stops the robot, so that the map stops growing and both browsers catch up."""
    app, _link, tool, tap, agent, stopped = station
    tool.wait_matched("cmd_scan")
    tool.publish("cmd_scan", m.scan_command(math.radians(-120), math.radians(120), math.radians(60)))
    wait_until(lambda: app.map_worker.stats.voxels > 20_000, 60, "a pan sweep to map the cell", interval=0.2)
    agent.stop()
    stopped.append(True)
    voxels: list[int] = []

    def settled() -> bool:
        voxels.append(app.map_worker.stats.voxels)
        return (len(voxels) > 20 and voxels[-1] == voxels[-20] and app.map_worker.stats.queue_len == 0
                and all(not c.map.progress().pending for c in app.scene_view.client_scenes()))

    wait_until(settled, 90, "the map to stop growing and both browsers to catch up", interval=0.1)
    held = [decode_frames([]) for _ in browsers]
    seen = [0] * len(browsers)
    why: list[str | None] = ["not looked at"] * len(browsers)

    def holds_the_map() -> bool:
        for i, b in enumerate(browsers):
            frames = tap.browser(i)
            decode_frames([f for _, f in frames[seen[i]:]], held[i])
            seen[i] = len(frames)
            why[i] = map_mismatch(held[i], app.map_worker, app.scene_view.client_scene(b.client).style)
        return all(w is None for w in why)

    try:
        wait_until(holds_the_map, 30, "both browsers' frames to hold the map", interval=0.5)
    except AssertionError:
        raise AssertionError(f"what the browsers hold is not the map: {why}") from None
