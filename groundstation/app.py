"""The ground station web app (viser): the shared 3D scene, one control panel per browser, the
pilot lock, the pilot's heartbeat and input, cmd_vel streaming, and the render loop that ties the
robot link to the browsers.

The app composes the live station: it owns the map (a :class:`~groundstation.map_worker.MapWorker`
subscribed to the link's telemetry); in review mode the map is the replay's, rebuilt as t moves.
Browsers reach it through the :class:`~groundstation.gateway.StationGateway` (token, Origin, the
input page); viser itself listens on a loopback port that admits only the gateway.

Every drive mode (keys and pad, the hold button, jog, the latched drive, click-to-go goals)
depends on the pilot's heartbeat, the input page's messages (10 Hz, from the page's worker): when
they stop for HEARTBEAT_TIMEOUT_S (a frozen browser, a lost network), or the tab is hidden, or the
page itself stops running, the streamer stops streaming and the watchdog here stops the robot,
unticks the latched drive and cancels the goal. Nothing restarts by itself: a key still held when
the heartbeat comes back counts only once it has been released.

Threads: Zenoh's (telemetry into :class:`~groundstation.link.RobotLink`, which hands it to the map
worker's inbox), the map worker, the cmd_vel streamer (20 Hz while driving), viser's (GUI
callbacks), the gateway's (HTTP, websockets, the input pages' messages), the pilot watchdog
(20 Hz), and one render thread here that pushes the robot at 25 Hz, the live scans at 10 Hz,
the dirty map chunks at 2 Hz within a byte budget, the gamma layer at 1 Hz, and the status text
and notifications at 4 Hz.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Literal

import viser

from groundstation.access import check_bind, new_token
from groundstation.drive import DriveStreamer
from groundstation.gateway import StationGateway, admit_only_gateway
from groundstation.gui_bounds import GuiBounds
from groundstation.input_hub import InputHub
from groundstation.link import Notice, RobotLink
from groundstation.map_worker import MapWorker
from groundstation.mapping.mission_map import MapConfig
from groundstation.overlays import ray_floor
from groundstation.panel import ClientPanel
from groundstation.pilot import PilotLock
from groundstation.pilot_input import HEARTBEAT_TIMEOUT_S, HELD_FRESH_S, InputBeat, StopPress, input_twist
from groundstation.presets import DRIVE_LIMITS
from groundstation.recording.writer import RecordingHealth
from groundstation.scene import SceneView
from groundstation.status_text import detail_markdown, status_html
from robot_agent.description import RobotDescription
from robot_agent.model.urdf import build_urdf

log = logging.getLogger("mirrax.station")

RENDER_HZ = 25.0
MAP_PERIOD_S = 0.5
MAP_BYTES_PER_S = 4_000_000  # cap on map traffic per browser: a redraw of 5 M points takes ~11 s
NOTICE_REPEAT_S = 3.0  # the same notice again within this is not shown again
NOTICE_COLOURS = {"refusal": "red", "fault": "orange", "warning": "yellow", "info": "blue"}
WATCH_PERIOD_S = 0.05  # how often the pilot watchdog looks at the heartbeat


class StationApp:
    def __init__(self, desc: RobotDescription, link: RobotLink, *, map_config: MapConfig | None = None,
                 host: str = "127.0.0.1", port: int = 8080, gamepad: bool = True, review: bool = False,
                 token: str | None | Literal["new"] = "new", allow_origins: tuple[str, ...] = (),
                 site: Any | None = None) -> None:
        """``review``: ``link`` is a :class:`~groundstation.review.MissionReplay` (a recorded
        mission, which builds its own map): a Timeline replaces every control that would command a
        robot. Live, the map worker is subscribed to the link here: make the app before starting
        the link, so that the map misses nothing. ``gamepad``: read gamepads in the browsers.
        ``token``: the operator token ("new": make one; None: none, loopback only, else
        :class:`~groundstation.access.AccessError`); ``allow_origins``: origins let in besides
        the station's own. ``site``: the site model (groundstation.mapping.attenuation) the live
        gamma estimate attenuates through; None: free space."""
        self.token = new_token() if token == "new" else token
        check_bind(host, self.token)
        self.allow_origins = tuple(allow_origins)
        self.desc = desc
        self.link = link
        self.review = review
        self.map_worker: MapWorker | None = None
        if not review:
            self.map_worker = MapWorker(desc, map_config, site)
            link.on_telemetry(self.map_worker.add_message)
        self.host = host
        self.requested_port = port
        self.urdf_text = build_urdf(desc)
        self.pilot = PilotLock()
        self.inputs = InputHub(self._on_input, gamepad=gamepad and not review)
        self.bounds = GuiBounds()
        self.drive = DriveStreamer(link.send_twist, rate_hz=DRIVE_LIMITS.stream_hz,
                                   hold_timeout_s=DRIVE_LIMITS.hold_timeout_s, steer_timeout_s=HEARTBEAT_TIMEOUT_S,
                                   permit=self.drive_permitted,
                                   on_denied=lambda: self._actions.submit(self._check_pilot, True))
        # The input pages' stops publish and wait (send_estop): not in the gateway's event loop.
        self._actions = ThreadPoolExecutor(max_workers=1, thread_name_prefix="station-input")
        self._goal_in_flight = False
        self._lapse_told = False
        # After a lapse (or a change of pilot) the page's input counts again only once nothing is
        # held: a key still down when the heartbeat comes back does not restart the robot.
        self._input_armed = False
        self._held: dict[int, bool] = {}
        self.panels: dict[int, ClientPanel] = {}
        self._panels_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._recent_notices: dict[tuple[str, str], float] = {}
        self._drive_refused = threading.Event()
        self._camera_set = False
        self._urdf_checked = False
        # The mission recording's health (set by whoever records: mirrax.commands.station), shown to all.
        self.recording_health: Callable[[], RecordingHealth] | None = None
        self._recording_error_told = False
        self._watch: threading.Thread | None = None
        self.gateway: StationGateway | None = None
        self.server: viser.ViserServer | None = None
        self.scene_view: SceneView | None = None

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        # viser prints a banner to stdout; the station's own output is one line, so send it to the log.
        # viser listens on a loopback port of its own that admits only the gateway; browsers come in
        # through the gateway on the station's host and port.
        banner = io.StringIO()
        with contextlib.redirect_stdout(banner):
            self.server = viser.ViserServer(host="127.0.0.1", port=0, label="MIRRAX ground station", verbose=False)
        log.debug("viser: %s", banner.getvalue().strip())
        server = self.server
        self.gateway = StationGateway(self.host, self.requested_port, token=self.token, viser_port=server.get_port(),
                                      input_handler=self.inputs.serve, extra_origins=self.allow_origins)
        admit_only_gateway(server, self.gateway.secret)
        try:
            self.gateway.start()
        except BaseException:
            with contextlib.redirect_stdout(io.StringIO()):
                server.stop()
            raise
        self.inputs.attach(self.gateway.call_soon)
        server.gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False, control_width="large",
                                   brand_color=(255, 140, 0))
        if self.map_worker is not None:
            self.map_worker.start()
        map_view = self.link.map_view if self.review else self.map_worker
        self.scene_view = SceneView(server, self.desc, self.urdf_text, map_view)
        if self.review:
            self._build_timeline()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        server.scene.on_click()(self._on_scene_click)
        self.pilot.on_change(self._on_pilot_change)
        self.link.on_status(self._on_status)
        self.drive.start()
        self._thread = threading.Thread(target=self._render_loop, name="station-render", daemon=True)
        self._thread.start()
        if not self.review:
            self._watch = threading.Thread(target=self._watch_pilot, name="station-pilot-watch", daemon=True)
            self._watch.start()

    @property
    def port(self) -> int:
        return self.gateway.port if self.gateway is not None else self.requested_port

    @property
    def url(self) -> str:
        """The URL to open (with the token): printed once."""
        if self.gateway is None or self.gateway.policy is None:
            return f"http://{self.host}:{self.requested_port}/"
        return self.gateway.policy.url(self.host)

    def close(self) -> None:
        self._stop.set()
        for thread in (self._thread, self._watch):
            if thread is not None:
                thread.join(timeout=3)
        self.drive.stop()
        self.drive.close()
        self._actions.shutdown(wait=False, cancel_futures=True)
        if self.map_worker is not None:
            self.map_worker.close()
        if self.gateway is not None:
            self.gateway.close()
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):  # viser prints "Server stopped"
                self.server.stop()

    # -- review mode: the timeline (server-scoped: one replay, every browser sees the same t) ----

    def _build_timeline(self) -> None:
        from groundstation.review import SPEEDS

        gui = self.server.gui
        rp = self.link
        self._map_generation = rp.map_generation
        self._seek_seq = rp.seek_seq
        self._shown_t: float | None = None
        self._shown_playing: bool | None = None
        speeds = [f"{s:g}x" for s in SPEEDS]
        with gui.add_folder("Timeline", order=2):
            self.tl_text = gui.add_html("", order=0)
            self.tl_play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, color="green")
            self.tl_speed = self.bounds.choice(gui.add_dropdown("Speed", speeds, initial_value="1x"), tuple(speeds))
            self.tl_slider = self.bounds.number(gui.add_slider(
                "Time (s)", 0.0, max(math.ceil(rp.duration / 0.05) * 0.05, 0.05), 0.05, 0.0))
            self.tl_goto = self.bounds.number(gui.add_number(
                "Go to time (s)", 0.0, min=0.0, max=round(rp.duration, 2) + 0.01, step=0.01))

        def on_play(event) -> None:
            if rp.playing:
                rp.pause()
            else:
                rp.play()
            self._refresh_timeline(force=True)

        def on_slider(event) -> None:
            if event.client_id is not None:  # the server moving the slider along is not a seek
                rp.request_seek(self.bounds.value(self.tl_slider))

        def on_goto(event) -> None:
            if event.client_id is not None:
                rp.request_seek(self.bounds.value(self.tl_goto))

        def on_speed(event) -> None:
            chosen = self.bounds.chosen(self.tl_speed)
            if chosen is not None:
                rp.set_speed(float(chosen.rstrip("x")))

        self.tl_play.on_click(on_play)
        self.tl_speed.on_update(on_speed)
        self.tl_slider.on_update(on_slider)
        self.tl_goto.on_update(on_goto)
        self._refresh_timeline(force=True)

    def _refresh_timeline(self, force: bool = False) -> None:
        rp = self.link
        (t, snap), playing = rp.view(), rp.playing
        if playing != self._shown_playing:
            self._shown_playing = playing
            self.tl_play.label = "Pause" if playing else "Play"
            self.tl_play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY
            self.tl_play.color = "yellow" if playing else "green"
        if not force and t == self._shown_t:
            return
        self._shown_t = t
        if abs(float(self.tl_slider.value) - t) > 0.025:
            self.tl_slider.value = round(t / 0.05) * 0.05
        pose = snap.pose
        where = (f" · x {pose[0]:.3f} m · y {pose[1]:.3f} m · θ {math.degrees(pose[2]):.1f}°"
                 if pose is not None else " · no pose yet")
        self.tl_text.content = (f'<div style="font-size:0.9em;padding:2px 2px;font-family:monospace">'
                                f"t {t:.3f} s / {rp.duration:.2f} s{where}</div>")

    def _review_tick(self, sv: SceneView) -> None:
        rp = self.link
        if rp.map_generation != self._map_generation:
            self._map_generation = rp.map_generation
            sv.reset_map(rp.map_view)
        if rp.seek_seq != self._seek_seq:
            self._seek_seq = rp.seek_seq
            sv.set_trail(rp.track_xy())

    # -- browsers -------------------------------------------------------------------------------

    def _on_connect(self, client: viser.ClientHandle) -> None:
        panel = ClientPanel(self, client)
        with self._panels_lock:
            self.panels[client.client_id] = panel
        self.inputs.set_role(client.client_id, "pilot" if self.pilot.is_pilot(client.client_id) else "observer")
        pose = self.link.snapshot().pose
        if pose is not None:
            self._aim_camera(client, pose)
        for notice in getattr(self.link, "load_notices", ()):
            panel.notify(notice.title, notice.body, NOTICE_COLOURS.get(notice.level, "gray"))

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            self.panels.pop(client.client_id, None)
        self.inputs.unbind(client.client_id)
        self._held.pop(client.client_id, None)
        if self.pilot.release(client.client_id):
            log.warning("the pilot's browser (client %d) closed: robot stopped", client.client_id)

    def _panels(self) -> list[ClientPanel]:
        with self._panels_lock:
            return list(self.panels.values())

    def _on_pilot_change(self, old: int | None, new: int | None) -> None:
        if old is not None:
            self.drive.stop()  # losing a pilot stops the robot at once (zero twist, no more stream)
            if self._goal_in_flight:
                self.cancel_goal()  # nobody is watching it any more
            self.inputs.set_role(old, "observer")
        self._input_armed = new is not None and not self._held.get(new, False)
        if new is not None:
            self.inputs.set_role(new, "pilot")
        log.info("pilot: %s -> %s", old, new)
        for panel in self._panels():
            panel.refresh_pilot()

    def release(self, client_id: int) -> None:
        self.pilot.release(client_id)

    # -- the pilot's heartbeat and input ----------------------------------------------------------

    def drive_permitted(self) -> bool:
        """A drive mode may run: there is a pilot and its browser's heartbeat is fresh."""
        pilot = self.pilot.pilot
        return pilot is not None and self.inputs.fresh(pilot)

    def _on_input(self, client_id: int, msg: InputBeat | StopPress) -> None:
        """An input page's message (the gateway's thread: nothing here may block)."""
        if isinstance(msg, StopPress):
            self._actions.submit(self.emergency_stop, client_id)  # any browser may stop, as the STOP button
            return
        if self.review:
            return
        panel = self.panels.get(client_id)
        scale = self.bounds.value(panel.scale) if panel is not None and hasattr(panel, "scale") else 0.0
        twist = input_twist(msg, scale=scale, gamepad=self.inputs.gamepad) if msg.visible else None
        self._held[client_id] = twist is not None
        if not self.pilot.is_pilot(client_id):
            return  # an observer's keys and pad do nothing
        if twist is None and msg.visible and msg.main_age_ms < HELD_FRESH_S * 1e3:
            self._input_armed = True  # released, as the page itself says (not a stale page's "nothing")
        elif twist is not None and not self._input_armed:
            twist = None  # held since before the lapse or the change of pilot: release first
        self.drive.steer(twist)

    def _watch_pilot(self) -> None:
        """Stop everything the pilot set going once its heartbeat lapses (the streamer has already
        stopped streaming; this unticks the latched drive, cancels the goal and says why)."""
        while not self._stop.wait(WATCH_PERIOD_S):
            try:
                self._check_pilot()
            except Exception:  # noqa: BLE001 - the watchdog must keep running
                log.exception("pilot watchdog failed")

    def _check_pilot(self, denied: bool = False) -> None:
        """``denied``: the streamer has just refused to stream for want of a heartbeat."""
        if self._goal_in_flight and self.scene_view is not None and self.scene_view.goal_node is None:
            self._goal_in_flight = False  # reached (the marker is cleared on arrival)
        pilot = self.pilot.pilot
        if pilot is None or (self.inputs.fresh(pilot) and not denied):
            self._lapse_told = False
            return
        self._input_armed = False  # whatever the page held before the lapse does not count after it
        panel = self.panels.get(pilot)
        latched = panel is not None and not panel.review and bool(panel.drive_enabled.value)
        if self.drive.active is None and not latched and not self._goal_in_flight and not denied:
            return
        reason = self.inputs.why_stale(pilot) if not self.inputs.fresh(pilot) else "the heartbeat lapsed"
        log.warning("pilot (client %d): %s: robot stopped", pilot, reason)
        self.drive.stop()
        if self._goal_in_flight:
            self.cancel_goal()
        if latched:
            panel.drive_enabled.value = False
        if panel is not None and not self._lapse_told:
            self._lapse_told = True
            panel.notify("Robot stopped", f"{reason}: every drive mode needs this browser's heartbeat. "
                         "Nothing restarts by itself.", "red")

    # -- commands that involve several parts ----------------------------------------------------

    def emergency_stop(self, client_id: int | None) -> None:
        self.drive.stop()
        self.link.send_estop(True)
        self._goal_in_flight = False
        log.warning("software stop pressed (client %s)", client_id)
        for panel in self._panels():
            if panel.review:
                continue
            if panel.drive_enabled.value:
                panel.drive_enabled.value = False
            panel.snap_back()
        self.scene_view.clear_goal()

    def go_to_click(self, client_id: int, origin, direction) -> None:
        p = ray_floor(origin, direction)
        snap = self.link.snapshot()
        panel = self.panels.get(client_id)
        if p is None or snap.pose is None:
            if panel is not None:
                panel.client.add_notification("No floor point", "Click on the floor (z = 0) to set a goal.",
                                              color="yellow", auto_close_seconds=4.0)
            return
        if not self.drive_permitted():
            if panel is not None:
                panel.notify("No goal sent", f"{self.inputs.why_stale(client_id)}: a goal needs this browser's "
                             "heartbeat.", "yellow")
            return
        self.drive.stop()
        self._goal_in_flight = True
        self.link.send_goal(float(p[0]), float(p[1]), snap.pose[2])
        self.scene_view.show_goal(float(p[0]), float(p[1]))

    def cancel_goal(self) -> None:
        self._goal_in_flight = False
        self.link.send_mode(cancel=True)
        self.scene_view.clear_goal()

    def _on_scene_click(self, event) -> None:
        panel = self.panels.get(event.client_id)
        if panel is not None:
            panel.on_scene_click(event.ray_origin, event.ray_direction)

    def _on_status(self, status) -> None:
        # In Zenoh's thread: only flag; the render thread acts.
        if status.last_command == "cmd_vel" and status.last_outcome.startswith("refused") and self.drive.active:
            self._drive_refused.set()

    # -- the render loop ------------------------------------------------------------------------

    def _aim_camera(self, client: viser.ClientHandle, pose) -> None:
        # as the browser's view mode frames the robot (groundstation.views), so that chase is not undone
        self.scene_view.views.centre(client, pose, self.scene_view.rear_extent_m)

    def _render_loop(self) -> None:
        period = 1.0 / RENDER_HZ
        due = {"scans": 0.0, "map": 0.0, "gamma": 0.0, "panels": 0.0}
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self._render_tick(now, due)
            except Exception:  # noqa: BLE001 - the view must keep running
                log.exception("render tick failed")
            next_t += period
            if next_t < time.monotonic():
                next_t = time.monotonic()
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _render_tick(self, now: float, due: dict[str, float]) -> None:
        sv = self.scene_view
        if self.review:
            self._review_tick(sv)
        snap = self.link.snapshot()
        if snap.pose is not None and not self._camera_set:
            self._camera_set = True
            # Not server.initial_camera: it reaches a new browser on the shared stream, which may come
            # after the browser's own view (chase) was set on its own stream, and would undo it.
            for panel in self._panels():
                self._aim_camera(panel.client, snap.pose)
        if self._drive_refused.is_set():
            self._drive_refused.clear()
            self.drive.stop()
            for panel in self._panels():
                if not panel.review and panel.drive_enabled.value:
                    panel.drive_enabled.value = False
        sv.update_robot(snap.pose, snap.joints)
        sv.update_goal(snap.pose)
        if now >= due["scans"]:
            due["scans"] = now + 0.1
            sv.update_scans()
        if now >= due["map"]:
            due["map"] = now + MAP_PERIOD_S
            sv.update_map(int(MAP_BYTES_PER_S * MAP_PERIOD_S))
        if now >= due["gamma"]:
            due["gamma"] = now + 1.0
            sv.update_gamma()
            sv.update_estimate()
            self._check_robot_urdf()
        self._flush_notices(now)
        if now >= due["panels"]:
            due["panels"] = now + 0.25
            if self.review:
                self._refresh_timeline()
            recording = self.recording_health() if self.recording_health is not None else None
            if recording is not None and recording.error and not self._recording_error_told:
                self._recording_error_told = True
                self._broadcast(Notice("fault", "Recording stopped", f"{recording.error}. The file keeps what was "
                                       "written before; the robot is not affected."))
            status_md = status_html(snap, sv.drawn_joints, pilot=self.pilot.pilot,
                                    replay=self.link if self.review else None, recording=recording)
            detail_md = detail_markdown(snap, sv.map, sv.chunks, recording=recording)
            for panel in self._panels():
                panel.update_status(status_md, detail_md, snap)

    def _check_robot_urdf(self) -> None:
        if self._urdf_checked or self.link.robot_urdf is None:
            return
        self._urdf_checked = True
        if self.link.robot_urdf.strip() != self.urdf_text.strip():
            self._broadcast(Notice("warning", "Robot description differs",
                                   "The robot's robot_description is not the one built from this station's "
                                   "assets/mirrax.toml: the drawing and the previews may not match the robot."))

    def _flush_notices(self, now: float) -> None:
        for notice in self.link.take_notices():
            key = (notice.title, notice.body)
            if now - self._recent_notices.get(key, -math.inf) < NOTICE_REPEAT_S:
                continue
            self._recent_notices[key] = now
            self._broadcast(notice)
        if len(self._recent_notices) > 500:
            self._recent_notices = {k: t for k, t in self._recent_notices.items() if now - t < NOTICE_REPEAT_S}

    def _broadcast(self, notice: Notice) -> None:
        for panel in self._panels():
            panel.notify(notice.title, notice.body, NOTICE_COLOURS.get(notice.level, "gray"))
