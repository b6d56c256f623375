"""One browser's control panel: built per client, because controls are enabled only for the pilot.

Every command callback checks the pilot lock on the server (a disabled control in the browser is
a courtesy, not the guard). The software stop is the one exception: any browser may stop the robot.
Callbacks with ``client_id`` None come from the server setting a value (snap-back, status sync)
and never send commands.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import TYPE_CHECKING

import viser
from viser.extras import ViserUrdf

from groundstation.input_hub import input_frame_html
from groundstation.overlays import outline_segments, yaw_wxyz
from groundstation.presets import DRIVE_LIMITS, LEG_PRESETS, PRESETS_BY_LABEL, needs_port_transit
from groundstation.scene import joint_cfg, load_urdf
from groundstation.views import ViewPanel
from robot_agent.model.report import ConfigurationError, ModelReport, model_report
from robot_agent.wire import messages as m

if TYPE_CHECKING:
    from groundstation.app import StationApp

log = logging.getLogger("mirrax.station.panel")

GHOST_RGBA = (0.35, 0.75, 1.0, 0.35)
JOG_OPTIONS = ("+X", "−X", "+Y", "−Y", "⟲ yaw", "⟳ yaw")
GHOST_SHOWN_ABOVE = math.radians(1.0)
# The port-transit button's two labels: it starts the robot's assistant, or ends the one running.
TRANSIT_START = "Transit port"
TRANSIT_STOP = "End port transit"


def _deg(r: float) -> float:
    return math.degrees(r)



def balance_line(r: ModelReport) -> str:
    """The paper's mass balance at the target, as the model answers it."""
    if r.counter_mass_status == "balanced":
        return f"balanced: the CoM is {r.counter_mass_residual_m * 1000:.0f} mm from the geometric centre"
    if r.counter_mass_status == "needs_mass":
        return f"counter-mass to balance: **{r.counter_mass_per_leg_kg:.1f} kg** per leg"
    return "equal counter-masses cannot balance it here"

class ClientPanel:
    def __init__(self, app: StationApp, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.id = client.client_id
        self.desc = app.desc
        self._pilot_controls: list = []
        self._last_status_md = ""
        self._last_detail_md = ""
        self._ghost: ViserUrdf | None = None
        self._setting_preset = False  # while a preset assigns both leg sliders
        self._ghost_frame = None
        self._ghost_visible = False
        self._ghost_pose: tuple | None = None
        self.review = bool(getattr(app, "review", False))
        if self.review:
            self._build_review()
        else:
            self._build()
            self.refresh_pilot()

    # -- building -------------------------------------------------------------------------------

    def _pilot_only(self, handle):
        self._pilot_controls.append(handle)
        return handle

    def _build(self) -> None:
        gui = self.client.gui
        lim = self.desc.limits
        self.banner = gui.add_markdown("", order=0)
        self.stop_button = gui.add_button(
            "SOFTWARE STOP", color="red", icon=viser.Icon.HAND_STOP, order=1,
            hint="Latches on the robot at once; any browser may press it (hotkey: space). Not the safety "
                 "function: that is the robot's hardware stop (power cut)")
        self.stop_button.on_click(self._on_stop)
        self.stop_command = gui.add_command("Software stop: stop the robot (latched)", hotkey="space",
                                            icon=viser.Icon.HAND_STOP)
        self.stop_command.on_trigger(self._on_stop)
        self.reset_button = self._pilot_only(gui.add_button(
            "Release stop", color="gray", order=2,
            hint="Release the latched software stop; nothing restarts by itself"))
        self.reset_button.on_click(self._on_reset)
        self.control_button = gui.add_button("Take control", color="blue", icon=viser.Icon.STEERING_WHEEL, order=3)
        self.control_button.on_click(self._on_control)
        # The input page (keys, gamepad, the heartbeat every drive mode needs), outside the tabs so
        # that it stays loaded whichever tab is open.
        self.input_frame = gui.add_html(input_frame_html(self.app.inputs.bind(self.id)), order=3.5)
        self.status_md = gui.add_html("", order=4)

        tabs = gui.add_tab_group(order=5)
        with tabs.add_tab("Drive", viser.Icon.CAR):
            d = DRIVE_LIMITS
            self.drive_enabled = self._pilot_only(gui.add_checkbox(
                "Drive enabled", False, hint="Stream cmd_vel at 20 Hz with the velocities below while ticked"))
            self.vx = self._pilot_only(gui.add_number("vx (m/s)", 0.0, min=-d.max_linear, max=d.max_linear, step=0.01))
            self.vy = self._pilot_only(gui.add_number("vy (m/s)", 0.0, min=-d.max_linear, max=d.max_linear, step=0.01))
            self.wz = self._pilot_only(gui.add_number("yaw rate (deg/s)", 0.0, min=-d.max_yaw_rate_deg,
                                                      max=d.max_yaw_rate_deg, step=1.0))
            self.scale = self._pilot_only(gui.add_slider("Speed scale", 0.1, 1.0, 0.05, 0.5))
            self.hold = self._pilot_only(gui.add_button("Hold to drive", icon=viser.Icon.PLAYER_PLAY,
                                                        hint="Drives with the velocities above while held"))
            self.jog = self._pilot_only(gui.add_button_group(
                "Jog", JOG_OPTIONS, hint=f"One step: {d.jog_linear_m * 100:.0f} cm or {d.jog_yaw_deg:.0f} deg"))
            self.click_to_go = self._pilot_only(gui.add_checkbox(
                "Click floor to go", False,
                hint="Click a floor point in the 3D view: the robot drives there, legs fixed"))
            self.cancel_goal = self._pilot_only(gui.add_button("Cancel goal", color="gray"))
            self.transit = self._pilot_only(gui.add_button(
                TRANSIT_START, color="violet", icon=viser.Icon.DOOR_ENTER,
                hint="Face the port roughly, arm lowered: the robot finds the port with its front LiDAR, "
                     "lines up, folds to the straight line, drives through and opens to U inside. "
                     "Any drive, leg or arm command, or STOP, ends it at once"))
        for h in (self.drive_enabled, self.vx, self.vy, self.wz, self.scale):
            h.on_update(self._on_drive_changed)
        self.hold.on_hold(self._on_hold, callback_hz=DRIVE_LIMITS.stream_hz)
        self.jog.on_click(self._on_jog)
        self.cancel_goal.on_click(self._on_cancel_goal)
        self.transit.on_click(self._on_transit)

        with tabs.add_tab("Legs", viser.Icon.ADJUSTMENTS):
            l1, l2 = lim.legs
            # Whole-degree ends inside the joint limits: the slider's 1-degree grid then holds every
            # preset exactly (from -5.7 deg, a browser's slider snaps 90 to 89.3 or 90.3).
            self.leg1 = self._pilot_only(gui.add_slider("Leg 1 φ1 (deg)", math.ceil(_deg(l1.lo)),
                                                        math.floor(_deg(l1.hi)), 1.0, 0.0))
            self.leg2 = self._pilot_only(gui.add_slider("Leg 2 φ2 (deg)", math.ceil(_deg(l2.lo)),
                                                        math.floor(_deg(l2.hi)), 1.0, 0.0))
            self.preset = self._pilot_only(gui.add_button_group("Preset", [p.label for p in LEG_PRESETS]))
            self.preview_md = gui.add_markdown("")
            self.port_transit = self._pilot_only(gui.add_checkbox(
                "Port transit mode", False,
                hint="Allows the straight line (90, -90) deg; applied before such a target"))
            self.apply_legs = self._pilot_only(gui.add_button("Apply legs", color="green", icon=viser.Icon.CHECK))
        self.leg1.on_update(self._on_leg_target)
        self.leg2.on_update(self._on_leg_target)
        self.preset.on_click(self._on_preset)
        self.port_transit.on_update(self._on_port_transit)
        self.apply_legs.on_click(self._on_apply_legs)

        with tabs.add_tab("Arm", viser.Icon.CAMERA):
            self.lift = self._pilot_only(gui.add_slider("Lift (deg)", lim.arm_lift_deg.lo, lim.arm_lift_deg.hi, 1.0,
                                                        lim.arm_lift_deg.lo))
            self.pan = self._pilot_only(gui.add_slider("Pan (deg)", lim.pan_deg.lo, lim.pan_deg.hi, 1.0, 0.0))
            self.tilt = self._pilot_only(gui.add_slider("Tilt (deg)", lim.tilt_deg.lo, lim.tilt_deg.hi, 1.0, 0.0))
            self.apply_arm = self._pilot_only(gui.add_button("Apply arm", color="green", icon=viser.Icon.CHECK))
            pan = {"min": lim.pan_deg.lo, "max": lim.pan_deg.hi, "step": 1.0}
            self.sweep_from = self._pilot_only(gui.add_number("Sweep from (deg)", -90.0, **pan))
            self.sweep_to = self._pilot_only(gui.add_number("Sweep to (deg)", 90.0, **pan))
            self.sweep_rate = self._pilot_only(gui.add_number("Sweep rate (deg/s)", 15.0, min=1.0,
                                                              max=lim.pan_tilt_rate_deg, step=1.0))
            self.scan_button = self._pilot_only(gui.add_button(
                "Stop and scan", icon=viser.Icon.RADAR,
                hint="With the base stopped: sweep the pan while the top LiDAR and gamma record"))
        self.apply_arm.on_click(self._on_apply_arm)
        self.scan_button.on_click(self._on_scan)

        with tabs.add_tab("Status", viser.Icon.HEART_RATE_MONITOR):
            self.detail_md = gui.add_markdown("")
        self.view_panel = ViewPanel(self.client, self.app.scene_view, lambda: self.app.link.snapshot().pose,
                                    self.app.bounds)  # this browser's own camera, map colouring and layers
        # Commands read these through the station's own ranges (viser does not clamp what a browser sends).
        bounds = self.app.bounds
        for h in (self.vx, self.vy, self.wz, self.scale, self.leg1, self.leg2, self.lift, self.pan, self.tilt,
                  self.sweep_from, self.sweep_to, self.sweep_rate):
            bounds.number(h)
        bounds.choice(self.jog, JOG_OPTIONS)
        bounds.choice(self.preset, tuple(p.label for p in LEG_PRESETS))
        self._update_preview()

    def _build_review(self) -> None:
        """Review mode: a recorded mission, no robot: status only, nothing that commands."""
        gui = self.client.gui
        self.banner = gui.add_markdown("**REVIEW** — a recorded mission; nothing here commands a robot.", order=0)
        self.status_md = gui.add_html("", order=4)
        tabs = gui.add_tab_group(order=5)
        with tabs.add_tab("Status", viser.Icon.HEART_RATE_MONITOR):
            self.detail_md = gui.add_markdown("")
        self.view_panel = ViewPanel(self.client, self.app.scene_view, lambda: self.app.link.snapshot().pose,
                                    self.app.bounds)

    # -- pilot lock -------------------------------------------------------------------------------

    @property
    def is_pilot(self) -> bool:
        return self.app.pilot.is_pilot(self.id)

    def refresh_pilot(self) -> None:
        if self.review:
            return
        pilot = self.app.pilot.pilot
        mine = pilot == self.id
        for h in self._pilot_controls:
            if isinstance(h, viser.GuiButtonGroupHandle):
                h.visible = mine  # viser cannot disable a button group: observers do not see it
            else:
                h.disabled = not mine
        if mine:
            self.control_button.label = "Release control"
            self.control_button.color = "gray"
            self.control_button.disabled = False
            self.banner.content = ("**PILOT** — this browser commands the robot. Closing it, or its freezing or "
                                   "losing the network, stops the robot within a second.")
        else:
            self.control_button.label = "Take control"
            self.control_button.color = "blue"
            self.control_button.disabled = pilot is not None
            self.banner.content = (
                "**OBSERVER** — another browser is piloting; controls are disabled (SOFTWARE STOP stays live)."
                if pilot is not None else "**OBSERVER** — nobody is piloting. Take control to drive.")
            if self.drive_enabled.value:
                self.drive_enabled.value = False
            if self.click_to_go.value:
                self.click_to_go.value = False

    def _guard(self, event) -> bool:
        """True if the event comes from this browser while it is the pilot; tells it otherwise."""
        if event.client_id is None:
            return False
        if not self.app.pilot.is_pilot(event.client_id):
            self.client.add_notification("Not in control", "Take control first: this browser is an observer.",
                                         color="yellow", auto_close_seconds=4.0)
            return False
        return True

    def _on_control(self, event) -> None:
        if event.client_id is None:
            return
        if self.is_pilot:
            self.app.release(self.id)
        elif not self.app.pilot.take(self.id):
            self.client.add_notification("Control is taken", "Another browser is piloting.", color="yellow",
                                         auto_close_seconds=4.0)

    # -- STOP -----------------------------------------------------------------------------------

    def _on_stop(self, event) -> None:
        self.app.emergency_stop(self.id)

    def _on_reset(self, event) -> None:
        if self._guard(event):
            self.app.link.send_estop(False)

    # -- drive ----------------------------------------------------------------------------------

    def drive_twist(self) -> tuple[float, float, float]:
        num = self.app.bounds.value
        s = num(self.scale)
        return (num(self.vx) * s, num(self.vy) * s, math.radians(num(self.wz)) * s)

    def _on_drive_changed(self, event) -> None:
        if event.client_id is None:
            if event.target is self.drive_enabled and not self.drive_enabled.value and self.is_pilot:
                self.app.drive.set_latched(None)
            return
        if not self._guard(event):
            return
        if self.drive_enabled.value:
            self.app.drive.set_latched(self.drive_twist())
        elif event.target is self.drive_enabled:
            self.app.drive.set_latched(None)  # unticked: one zero twist, then silence
            self.snap_back()

    def snap_back(self) -> None:
        for h in (self.vx, self.vy, self.wz):
            h.value = 0.0

    def _on_hold(self, event) -> None:
        if self._guard(event):
            self.app.drive.hold(self.drive_twist())

    def _on_jog(self, event) -> None:
        if not self._guard(event):
            return
        d = DRIVE_LIMITS
        v = d.jog_linear_m / d.jog_duration_s
        w = math.radians(d.jog_yaw_deg) / d.jog_duration_s
        chosen = self.app.bounds.chosen(self.jog)
        if chosen is None:
            return  # not one of the jog buttons (a tampered browser)
        twist = {"+X": (v, 0, 0), "−X": (-v, 0, 0), "+Y": (0, v, 0), "−Y": (0, -v, 0),
                 "⟲ yaw": (0, 0, w), "⟳ yaw": (0, 0, -w)}[chosen]
        self.app.drive.jog(tuple(float(c) for c in twist), d.jog_duration_s)

    def _on_cancel_goal(self, event) -> None:
        if self._guard(event):
            self.app.cancel_goal()

    def _on_transit(self, event) -> None:
        """Start the robot's port-transit assistant, or end the one running (the label says which)."""
        if not self._guard(event):
            return
        st = self.app.link.snapshot().status
        if st is not None and st.assist_active:
            self.app.link.send_mode(cancel=True)
        else:
            self.app.link.send_mode(assist=m.TRANSIT_PORT)

    def on_scene_click(self, origin, direction) -> None:
        if self.review:
            return
        if not (self.is_pilot and self.click_to_go.value):
            return
        self.app.go_to_click(self.id, origin, direction)

    # -- legs -----------------------------------------------------------------------------------

    def leg_target(self) -> tuple[float, float]:
        num = self.app.bounds.value
        return (math.radians(num(self.leg1)), math.radians(num(self.leg2)))

    def _on_preset(self, event) -> None:
        if not self._guard(event):
            return
        p = PRESETS_BY_LABEL[self.preset.value]
        # Both sliders, then one preview: a preview (and ghost) of the half-set pair (the new leg 1
        # with the old leg 2) must never be drawn, sent or left on screen.
        self._setting_preset = True
        try:
            self.leg1.value = p.phi1_deg
            self.leg2.value = p.phi2_deg
        finally:
            self._setting_preset = False
        self._update_preview()

    def _on_leg_target(self, event) -> None:
        if not self._setting_preset:
            self._update_preview()

    def _update_preview(self) -> None:
        phi1, phi2 = self.leg_target()
        try:
            r = model_report(self.desc, phi1, phi2)
        except ConfigurationError as exc:
            self.preview_md.content = f"**Target** ({self.leg1.value:.0f}, {self.leg2.value:.0f}) deg: {exc}"
            return
        fits = "fits" if r.footprint_width_m < 0.150 else "does not fit"
        port = needs_port_transit(self.desc, phi1, phi2)
        warn = []
        if r.det_min < 1e-3:
            warn.append("⚠ |det| ≈ 0: a three-wheel subset loses controllability")
        if r.support_margin_m <= 0:
            warn.append("⚠ CoM outside the support polygon")
        if port:
            warn.append("needs port-transit mode (sent first on Apply)")
        self.preview_md.content = (
            f"**Target ({r.legs_deg[0]:.0f}°, {r.legs_deg[1]:.0f}°)**  \n"
            f"footprint width **{r.footprint_width_m * 1000:.0f} mm** ({fits} a 150 mm port)  \n"
            f"GSI **{r.gsi['1234']:.3f}** (min 3-wheel {r.gsi_min:.3f})  \n"
            f"|det| min **{r.det_min:.3f}**, max {r.det_max:.3f}  \n"
            f"support margin **{r.support_margin_m * 1000:.0f} mm**  \n"
            f"{balance_line(r)}"
            + ("  \n" + "  \n".join(warn) if warn else "")
        )
        self.update_ghost(self.app.link.snapshot().pose, self.app.scene_view.drawn_joints)

    def _on_port_transit(self, event) -> None:
        if not self._guard(event):
            return
        self.app.link.send_mode(port_transit=1 if self.port_transit.value else 0)

    def _on_apply_legs(self, event) -> None:
        if not self._guard(event):
            return
        phi1, phi2 = self.leg_target()
        threading.Thread(target=self._apply_legs, args=(phi1, phi2), name="station-apply-legs", daemon=True).start()

    def _apply_legs(self, phi1: float, phi2: float) -> None:
        link = self.app.link
        status = link.snapshot().status
        if needs_port_transit(self.desc, phi1, phi2) and not (status and status.port_transit):
            link.send_mode(port_transit=1)
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline:
                s = link.snapshot().status
                if s is not None and s.port_transit:
                    break
                time.sleep(0.02)
        link.send_legs(phi1, phi2)

    # -- arm ------------------------------------------------------------------------------------

    def _on_apply_arm(self, event) -> None:
        if self._guard(event):
            num = self.app.bounds.value
            self.app.link.send_arm(arm_lift=math.radians(num(self.lift)), pan=math.radians(num(self.pan)),
                                   tilt=math.radians(num(self.tilt)))

    def _on_scan(self, event) -> None:
        if self._guard(event):
            num = self.app.bounds.value
            self.app.link.send_scan(math.radians(num(self.sweep_from)), math.radians(num(self.sweep_to)),
                                    math.radians(num(self.sweep_rate)))

    # -- ghost preview --------------------------------------------------------------------------

    def update_ghost(self, pose, joints: dict[str, float]) -> None:
        """Show the translucent robot at the leg target when it differs from the drawn legs."""
        if pose is None:
            return
        phi1, phi2 = self.leg_target()
        differs = (abs(phi1 - joints.get("leg_1", 0.0)) > GHOST_SHOWN_ABOVE
                   or abs(phi2 - joints.get("leg_2", 0.0)) > GHOST_SHOWN_ABOVE)
        if not differs:
            if self._ghost_visible and self._ghost_frame is not None:
                self._ghost_frame.visible = False
                self._ghost_visible = False
            return
        scene = self.client.scene
        if self._ghost is None:
            self._ghost_frame = scene.add_frame("/ghost", show_axes=False)
            self._ghost = ViserUrdf(self.client, load_urdf(self.app.urdf_text), root_node_name="/ghost",
                                    mesh_color_override=GHOST_RGBA)
        target = dict(joints)
        target["leg_1"], target["leg_2"] = phi1, phi2
        key = (round(pose[0], 3), round(pose[1], 3), round(pose[2], 3), round(phi1, 3), round(phi2, 3))
        if key != self._ghost_pose or not self._ghost_visible:
            self._ghost_pose = key
            self._ghost_frame.position = (pose[0], pose[1], self.desc.geometry.wheel_radius)
            self._ghost_frame.wxyz = yaw_wxyz(pose[2])
            self._ghost.update_cfg(joint_cfg(self._ghost, target))
            z = -self.desc.geometry.wheel_radius + 0.006
            scene.add_line_segments("/ghost/outline", outline_segments(self.desc, phi1, phi2, z), (90, 190, 255),
                                    thickness=2.0, thickness_units="screen")
        if not self._ghost_visible:
            self._ghost_frame.visible = True
            self._ghost_visible = True

    # -- status ---------------------------------------------------------------------------------

    def update_status(self, status_md: str, detail_md: str, snap) -> None:
        if status_md != self._last_status_md:
            self._last_status_md = status_md
            self.status_md.content = status_md
        if detail_md != self._last_detail_md:
            self._last_detail_md = detail_md
            self.detail_md.content = detail_md
        if self.review:
            return
        st = snap.status
        if st is not None and self.port_transit.value != st.port_transit:
            self.port_transit.value = st.port_transit
        label = TRANSIT_STOP if st is not None and st.assist_active else TRANSIT_START
        if self.transit.label != label:
            self.transit.label = label
        self.update_ghost(snap.pose, self.app.scene_view.drawn_joints)

    def notify(self, title: str, body: str, color: str) -> None:
        self.client.add_notification(title, body, color=color, auto_close_seconds=8.0)
