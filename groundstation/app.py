"""The ground station web app (viser): the shared 3D scene, one control panel per browser, the
pilot lock, cmd_vel streaming, and the render loop that ties the robot link to the browsers.

The app composes the live station: it owns the map (a :class:`~groundstation.map_worker.MapWorker`
subscribed to the link's telemetry); in review mode the map is the replay's, rebuilt as t moves.

Threads: Zenoh's (telemetry into :class:`~groundstation.link.RobotLink`, which hands it to the map
worker's inbox), the map worker, the cmd_vel streamer (20 Hz while driving), viser's (GUI
callbacks), and one render thread here that pushes the robot at 25 Hz, the live scans at 10 Hz,
the dirty map chunks at 2 Hz within a byte budget, the gamma layer at 1 Hz, and the status text
and notifications at 4 Hz.
"""

from __future__ import annotations

import contextlib
import html
import io
import logging
import math
import threading
import time

import numpy as np
import viser

from groundstation.drive import DriveStreamer
from groundstation.gamepad import Gamepad
from groundstation.link import Notice, RobotLink, Snapshot
from groundstation.map_worker import MapWorker
from groundstation.mapping.colour import gamma_colour_scale
from groundstation.mapping.gamma import SourceEstimate
from groundstation.mapping.mission_map import MapConfig
from groundstation.overlays import ray_floor
from groundstation.panel import ClientPanel
from groundstation.pilot import PilotLock
from groundstation.presets import DRIVE_LIMITS
from groundstation.scene import GAMMA_RANGE_CPS, SceneView
from robot_agent.description import RobotDescription
from robot_agent.model.urdf import build_urdf

log = logging.getLogger("mirrax.station")

RENDER_HZ = 25.0
MAP_PERIOD_S = 0.5
MAP_BYTES_PER_S = 4_000_000  # cap on map traffic per browser: a redraw of 5 M points takes ~11 s
NOTICE_REPEAT_S = 3.0  # the same notice again within this is not shown again
NOTICE_COLOURS = {"refusal": "red", "fault": "orange", "warning": "yellow", "info": "blue"}


class StationApp:
    def __init__(self, desc: RobotDescription, link: RobotLink, *, map_config: MapConfig | None = None,
                 host: str = "127.0.0.1", port: int = 8080, gamepad: bool = True, review: bool = False) -> None:
        """``review``: ``link`` is a :class:`~groundstation.review.MissionReplay` (a recorded
        mission, which builds its own map): a Timeline replaces every control that would command a
        robot. Live, the map worker is subscribed to the link here: make the app before starting
        the link, so that the map misses nothing."""
        self.desc = desc
        self.link = link
        self.review = review
        self.map_worker: MapWorker | None = None
        if not review:
            self.map_worker = MapWorker(desc, map_config)
            link.on_telemetry(self.map_worker.add_message)
        gamepad = gamepad and not review
        self.host = host
        self.requested_port = port
        self.urdf_text = build_urdf(desc)
        self.pilot = PilotLock()
        self.drive = DriveStreamer(link.send_twist, rate_hz=DRIVE_LIMITS.stream_hz,
                                   hold_timeout_s=DRIVE_LIMITS.hold_timeout_s)
        self.panels: dict[int, ClientPanel] = {}
        self._panels_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._recent_notices: dict[tuple[str, str], float] = {}
        self._drive_refused = threading.Event()
        self._camera_set = False
        self._urdf_checked = False
        self.gamepad = Gamepad(on_stop=lambda: self.emergency_stop(None)) if gamepad else None
        self._gamepad_status = self.gamepad.probe() if self.gamepad else "Gamepad: disabled (--no-gamepad)"
        log.info("%s", self._gamepad_status)
        self.server: viser.ViserServer | None = None
        self.scene_view: SceneView | None = None

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        # viser prints a banner to stdout; the station's own output is one line, so send it to the log.
        banner = io.StringIO()
        with contextlib.redirect_stdout(banner):
            self.server = viser.ViserServer(host=self.host, port=self.requested_port, label="MIRRAX ground station",
                                            verbose=False)
        log.debug("viser: %s", banner.getvalue().strip())
        server = self.server
        server.gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False, control_width="large",
                                   brand_color=(255, 140, 0))
        if self.map_worker is not None:
            self.map_worker.start()
        map_view = self.link.map_view if self.review else self.map_worker
        self.scene_view = SceneView(server, self.desc, self.urdf_text, map_view)
        self._build_view_controls()
        if self.review:
            self._build_timeline()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        server.scene.on_click()(self._on_scene_click)
        self.pilot.on_change(self._on_pilot_change)
        self.link.on_status(self._on_status)
        self.drive.start()
        if self.gamepad is not None:
            self.gamepad.start()
        self._thread = threading.Thread(target=self._render_loop, name="station-render", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        port = self.server.get_port() if self.server is not None else self.requested_port
        return f"http://{self.host}:{port}"

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3)
        self.drive.stop()
        self.drive.close()
        if self.gamepad is not None:
            self.gamepad.close()
        if self.map_worker is not None:
            self.map_worker.close()
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):  # viser prints "Server stopped"
                self.server.stop()

    def gamepad_status(self) -> str:
        return self._gamepad_status

    # -- shared view controls (server-scoped: every browser shares the one scene) ---------------

    def _build_view_controls(self) -> None:
        gui = self.server.gui
        sv = self.scene_view
        with gui.add_folder("View (shared)", order=100, expand_by_default=False):
            colour = gui.add_button_group("Colour map by", ["Height", "Gamma"])
            show_map = gui.add_checkbox("Map", True)
            show_scans = gui.add_checkbox("Live scans", True)
            show_trail = gui.add_checkbox("Trail", True)
            show_gamma = gui.add_checkbox("Gamma layer", True)
            show_overlays = gui.add_checkbox("Footprint / support", True)
            size = gui.add_slider("Point size (m)", 0.005, 0.06, 0.005, sv.view.point_size)
            centre = gui.add_button("Centre view on robot", icon=viser.Icon.FOCUS_CENTERED)
            clear = gui.add_button("Clear trail", color="gray")
            stops = gamma_colour_scale(*GAMMA_RANGE_CPS)
            legend = " ".join(f'<span style="background:{s.hex};padding:1px 6px;border-radius:3px;color:'
                              f'{"#000" if i > len(stops) // 2 else "#fff"}">{s.label}</span>'
                              for i, s in enumerate(stops))
            gui.add_html(f'<div style="font-size:0.8em;padding:2px 0">gamma rate (counts/s, log):<br>{legend}</div>')
        colour.on_click(lambda e: sv.set_colour_by(colour.value.lower()))
        show_map.on_update(lambda e: sv.set_map_visible(show_map.value))
        show_scans.on_update(lambda e: sv.set_scans_visible(show_scans.value))
        show_trail.on_update(lambda e: sv.set_trail_visible(show_trail.value))
        show_gamma.on_update(lambda e: sv.set_gamma_visible(show_gamma.value))
        show_overlays.on_update(lambda e: sv.set_overlays_visible(show_overlays.value))
        size.on_update(lambda e: sv.set_point_size(float(size.value)))
        clear.on_click(lambda e: sv.clear_trail())
        centre.on_click(lambda e: e.client is not None and self._aim_camera(e.client, self.link.snapshot().pose))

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
            self.tl_speed = gui.add_dropdown("Speed", speeds, initial_value="1x")
            self.tl_slider = gui.add_slider("Time (s)", 0.0, max(math.ceil(rp.duration / 0.05) * 0.05, 0.05), 0.05, 0.0)
            self.tl_goto = gui.add_number("Go to time (s)", 0.0, min=0.0, max=round(rp.duration, 2) + 0.01, step=0.01)

        def on_play(event) -> None:
            if rp.playing:
                rp.pause()
            else:
                rp.play()
            self._refresh_timeline(force=True)

        def on_slider(event) -> None:
            if event.client_id is not None:  # the server moving the slider along is not a seek
                rp.request_seek(float(self.tl_slider.value))

        def on_goto(event) -> None:
            if event.client_id is not None:
                rp.request_seek(float(self.tl_goto.value))

        self.tl_play.on_click(on_play)
        self.tl_speed.on_update(lambda e: rp.set_speed(float(self.tl_speed.value.rstrip("x"))))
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
        pose = self.link.snapshot().pose
        if pose is not None:
            self._aim_camera(client, pose)
        for notice in getattr(self.link, "load_notices", ()):
            panel.notify(notice.title, notice.body, NOTICE_COLOURS.get(notice.level, "gray"))

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            self.panels.pop(client.client_id, None)
        if self.pilot.release(client.client_id):
            log.warning("the pilot's browser (client %d) closed: robot stopped", client.client_id)

    def _panels(self) -> list[ClientPanel]:
        with self._panels_lock:
            return list(self.panels.values())

    def _on_pilot_change(self, old: int | None, new: int | None) -> None:
        if old is not None:
            self.drive.stop()  # losing a pilot stops the robot at once (zero twist, no more stream)
        log.info("pilot: %s -> %s", old, new)
        for panel in self._panels():
            panel.refresh_pilot()

    def release(self, client_id: int) -> None:
        self.pilot.release(client_id)

    # -- commands that involve several parts ----------------------------------------------------

    def emergency_stop(self, client_id: int | None) -> None:
        self.drive.stop()
        self.link.send_estop(True)
        log.warning("software stop pressed (client %s)", client_id)
        for panel in self._panels():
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
        self.drive.stop()
        self.link.send_goal(float(p[0]), float(p[1]), snap.pose[2])
        self.scene_view.show_goal(float(p[0]), float(p[1]))

    def cancel_goal(self) -> None:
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
        if pose is None:
            return
        x, y, th = pose
        # position first: viser moves look_at along with a new position
        client.camera.position = (x - 2.2 * math.cos(th) + 1.2 * math.sin(th),
                                  y - 2.2 * math.sin(th) - 1.2 * math.cos(th), 1.8)
        client.camera.look_at = (x + 0.3 * math.cos(th), y + 0.3 * math.sin(th), 0.15)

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
            x, y, _ = snap.pose
            self.server.initial_camera.position = (x - 2.2, y - 1.6, 1.8)
            self.server.initial_camera.look_at = (x + 0.3, y, 0.2)
            for panel in self._panels():
                self._aim_camera(panel.client, snap.pose)
        if self._drive_refused.is_set():
            self._drive_refused.clear()
            self.drive.stop()
            for panel in self._panels():
                if panel.drive_enabled.value:
                    panel.drive_enabled.value = False
        if self.gamepad is not None and self.pilot.pilot is not None:
            demand = self.gamepad.demand()
            if demand is not None:
                d = DRIVE_LIMITS
                self.drive.hold((demand[0] * d.max_linear * 0.5, demand[1] * d.max_linear * 0.5,
                                 math.radians(demand[2] * d.max_yaw_rate_deg * 0.5)))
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
            status_md, detail_md = self._status_text(snap)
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

    # -- status text ----------------------------------------------------------------------------

    def _status_text(self, snap: Snapshot) -> tuple[str, str]:
        st = snap.status
        drawn = self.scene_view.drawn_joints
        legs = f"φ1 {math.degrees(drawn.get('leg_1', 0.0)):.1f}°, φ2 {math.degrees(drawn.get('leg_2', 0.0)):.1f}°"
        dot = '<span style="color:{c};font-size:1.1em">&#9679;</span>'
        if self.review:
            rp = self.link
            state = f"playing {rp.speed:g}x" if rp.playing else "paused"
            link_txt = (f"{dot.format(c='#4dabf7')} <b>REVIEW</b> · {html.escape(rp.path.name)} · "
                        f"t {rp.t:.1f} / {rp.duration:.1f} s · {state}")
        elif snap.connected:
            lat = f"{snap.latency_ms:.0f} ms" if snap.latency_ms is not None else "–"
            link_txt = f"{dot.format(c='#2fb344')} <b>connected</b> · latency {lat}"
        elif math.isfinite(snap.age_s):
            link_txt = f"{dot.format(c='#e03131')} <b>NO LINK</b> · last message {snap.age_s:.1f} s ago"
        else:
            link_txt = f"{dot.format(c='#e03131')} <b>NO LINK</b> · waiting for the robot"
        if st is None:
            line2 = "mode – · battery –"
        else:
            stop = ('<span style="background:#e03131;color:#fff;padding:0 6px;border-radius:3px;font-weight:700">'
                    "SOFTWARE STOP LATCHED</span> · ") if st.estop else ""
            line2 = f"{stop}mode <b>{st.mode}</b> · battery {st.battery_v:.1f} V · loop {st.loop_hz:.0f} Hz"
        pilot = self.pilot.pilot
        line3 = f"drawn legs {legs} · " + ("recorded mission: no robot to command" if self.review else
                                           f"pilot {'client ' + str(pilot) if pilot is not None else 'none'}")
        last = ""
        if st is not None and st.last_command:
            colour = "#ff8787" if st.last_outcome.startswith("refused") else "#8ce99a"
            last = (f'<br>last: <code>{st.last_command}</code> '
                    f'<span style="color:{colour}">{html.escape(st.last_outcome)}</span>')
        status_md = (f'<div style="font-size:0.85em;line-height:1.5;padding:0 2px">'
                     f'{link_txt}<br>{line2}<br>{line3}{last}</div>')

        map_view = self.scene_view.map
        ms = map_view.stats
        cu = self.scene_view.chunks
        rates = snap.rates_hz
        rows = []
        if st is not None:
            rows += [
                ("mode", f"{st.mode}{' (software stop latched)' if st.estop else ''}"),
                ("pose source", st.pose_source or "–"),
                ("port transit", "on" if st.port_transit else "off"),
                ("GSI · margin · width", f"{st.gsi:.3f} · {st.support_margin_m * 1000:.0f} mm · "
                                         f"{st.footprint_width_m * 1000:.0f} mm"),
                ("loop", f"{st.loop_hz:.1f} Hz, p99 late {st.loop_jitter_ms:.1f} ms"),
                ("faults", "; ".join(st.faults) if st.faults else "none"),
            ]
        rows += [
            ("clock", f"odom stamp age {snap.stamp_age_ms or 0:.0f} ms" + (
                f" · robot clock offset ≈ {snap.clock_offset_ms:.0f} ms (removed from latency)"
                if snap.clock_offset_ms else "")),
            ("link", f"age {snap.age_s:.2f} s · odom {rates.get('odom', 0):.0f} Hz · "
                     f"top LiDAR {rates.get('scan_top', 0):.0f} Hz · gamma {rates.get('gamma', 0):.0f} Hz"),
            ("map", f"{ms.voxels:,} voxels ({map_view.config.voxel_size * 100:.0f} cm) · "
                    f"{len(cu.nodes)} chunks drawn · {len(cu.pending)} pending · {ms.memory_bytes / 1e6:.0f} MB"),
            ("scans", f"{ms.scans_placed:,} placed · queue {ms.queue_len} · dropped {ms.scans_dropped} · "
                      f"no pose {ms.scans_unplaced} · {ms.worker_ms:.1f} ms each"),
            ("gamma", f"{ms.gamma_readings:,} readings" + self._estimate_text(map_view.estimate)),
        ]
        detail = "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)
        if st is not None and st.servos:
            detail += "\n\n| servo | id | pos ° | °C | A | fault |\n|---|---|---|---|---|---|\n" + "\n".join(
                f"| {s.name} | {s.id} | {math.degrees(s.position):.1f} | {s.temperature_c:.0f} | {s.current_a:.2f} | "
                f"{('⚠ ' + s.fault) if s.fault else ('ok' if s.torque_on else 'torque off')} |"
                for s in st.servos
            )
        return status_md, detail

    @staticmethod
    def _estimate_text(est: SourceEstimate | None) -> str:
        if est is None:
            return " · no source estimate yet"
        p = est.position
        std = np.asarray(est.std_xyz)
        return (f" · source at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m ± {2 * float(std.max()):.2f} m (2σ), "
                f"{est.activity_bq / 1e6:.2f} MBq, from {est.n_readings} readings")
