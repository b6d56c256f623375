"""Per-browser views: each browser's camera follows the robot its own way, and its "View" folder.

View modes, each browser its own (viser's per-client camera, ``client.camera``):

- **Chase**: behind and above the robot, looking just ahead of it, following its pose smoothly.
  Everything between the camera and the robot's rear is cut away (the camera's near plane), so
  the robot stays in sight when a wall is behind it, as it is after the port.
- **Top-down**: above the robot looking straight down, +y of odom up the screen, following it;
  everything above CUT_ABOVE_Z_M (the ceiling, high pipework) is cut away the same way.
- **Free**: the user's own orbit; the station never moves this browser's camera.

"Centre on robot" aims the camera once, in any mode.

Following is a low-pass of the robot's pose (x, y and yaw, time constant FOLLOW_TAU_S), from
which the camera pose is computed, pushed at most FOLLOW_HZ and only when it moved by more than
PUSH_EPS_M: a robot standing still leaves the camera alone, so the user may orbit it until it
moves again. :meth:`ViewController.update` runs in the render thread (through
:meth:`groundstation.scene.SceneView.update_robot`); the mode is set from viser's GUI callbacks.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import viser

from groundstation.mapping.colour import GAMMA_SCALE_CPS, gamma_colour_scale

if TYPE_CHECKING:
    from groundstation.gui_bounds import GuiBounds
    from groundstation.scene import SceneView

log = logging.getLogger("mirrax.station.views")

ViewMode = Literal["chase", "top-down", "free"]
VIEW_LABELS: dict[str, ViewMode] = {"Chase": "chase", "Top-down": "top-down", "Free": "free"}
DEFAULT_VIEW: ViewMode = "chase"  # a new browser follows the robot: the starting camera lost it in the cell

FOLLOW_HZ = 10.0
FOLLOW_TAU_S = 0.35
PUSH_EPS_M = 0.002
CHASE_BACK_M = 1.8  # camera behind the robot's centre ...
CHASE_UP_M = 1.2  # ... and this high above the floor
CHASE_AHEAD_M = 0.3  # looking at a point this far ahead of the robot's centre ...
CHASE_LOOK_Z_M = 0.1  # ... at this height
CUT_BEHIND_MARGIN_M = 0.1  # chase cuts away what lies more than this behind the robot's rear ...
CUT_BEHIND_Z_M = 0.35  # ... taken at this height (the sensor head with the arm raised), so none of the robot is cut
TOP_DOWN_HEIGHT_M = 4.5
TOP_DOWN_TILT_M = 0.01  # off the vertical towards -y, so that +y is up the screen
CUT_ABOVE_Z_M = 1.2
NEAR_DEFAULT_M = 0.01  # viser's own near plane (free mode)

Vec3 = tuple[float, float, float]
Pose2D = tuple[float, float, float]


@dataclass(frozen=True)
class CameraPose:
    position: Vec3
    look_at: Vec3
    near: float


def chase_camera(pose: Pose2D, rear_extent_m: float) -> CameraPose:
    """Behind and above the robot, near plane at its rear (``rear_extent_m`` behind its centre)."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    position = (x - CHASE_BACK_M * c, y - CHASE_BACK_M * s, CHASE_UP_M)
    look_at = (x + CHASE_AHEAD_M * c, y + CHASE_AHEAD_M * s, CHASE_LOOK_Z_M)
    view = _unit(_sub(look_at, position))
    back = rear_extent_m + CUT_BEHIND_MARGIN_M
    rear = (x - back * c, y - back * s, CUT_BEHIND_Z_M)
    near = _dot(_sub(rear, position), view)  # the depth of the rear point, along the view
    return CameraPose(position, look_at, max(NEAR_DEFAULT_M, near))


def top_down_camera(pose: Pose2D) -> CameraPose:
    x, y, _ = pose
    return CameraPose((x, y - TOP_DOWN_TILT_M, TOP_DOWN_HEIGHT_M), (x, y, 0.0), TOP_DOWN_HEIGHT_M - CUT_ABOVE_Z_M)


def overview_camera(pose: Pose2D) -> CameraPose:
    """Behind, to the right and above the robot: the one-shot "Centre on robot" of free mode."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return CameraPose((x - 2.2 * c + 1.2 * s, y - 2.2 * s - 1.2 * c, 1.8), (x + 0.3 * c, y + 0.3 * s, 0.15),
                      NEAR_DEFAULT_M)


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit(a: Vec3) -> Vec3:
    n = math.sqrt(_dot(a, a))
    return (a[0] / n, a[1] / n, a[2] / n)


def _far(a: Vec3, b: Vec3, eps: float) -> bool:
    return max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2])) > eps


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class _ClientView:
    client: viser.ClientHandle
    mode: ViewMode
    filtered: Pose2D | None = None  # the low-passed robot pose the camera follows
    pushed: CameraPose | None = None  # the camera last sent to the browser


def push_camera(client: viser.ClientHandle, cam: CameraPose) -> None:
    """Send a camera pose to one browser (position first: viser moves look_at along with it)."""
    with client.atomic():
        client.camera.position = cam.position
        client.camera.look_at = cam.look_at
        client.camera.near = cam.near


class ViewController:
    """Each browser's view mode, and its camera following the robot in chase and top-down."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._views: dict[int, _ClientView] = {}
        self._last_update = -math.inf

    def mode(self, client_id: int) -> ViewMode:
        with self._lock:
            view = self._views.get(client_id)
            return view.mode if view is not None else DEFAULT_VIEW

    def set_mode(self, client: viser.ClientHandle, mode: ViewMode) -> None:
        """Follow the robot this way in this browser from now on (chase and top-down jump to it
        at the next update, then follow smoothly)."""
        if mode not in VIEW_LABELS.values():
            raise ValueError(f"unknown view mode {mode!r}")
        with self._lock:
            view = self._views.setdefault(client.client_id, _ClientView(client, mode))
            view.mode, view.filtered, view.pushed = mode, None, None
        if mode == "free" and client.camera.update_timestamp != 0.0:
            client.camera.near = NEAR_DEFAULT_M  # the user's orbit, uncut

    def add(self, client: viser.ClientHandle) -> None:
        """A new browser, in the default mode."""
        with self._lock:
            self._views.setdefault(client.client_id, _ClientView(client, DEFAULT_VIEW))

    def forget(self, client_id: int) -> None:
        with self._lock:
            self._views.pop(client_id, None)

    def centre(self, client: viser.ClientHandle, pose: Pose2D | None, rear_extent_m: float) -> None:
        """Aim this browser's camera at the robot once, as its mode frames it (free: from behind,
        to the right and above)."""
        if pose is None or client.camera.update_timestamp == 0.0:
            return
        with self._lock:
            view = self._views.get(client.client_id)
            mode = view.mode if view is not None else DEFAULT_VIEW
            cam = self._target(mode, pose, rear_extent_m) if mode != "free" else overview_camera(pose)
            if view is not None and mode != "free":
                view.filtered, view.pushed = pose, cam  # and follow on from there
            push_camera(client, cam)

    def update(self, pose: Pose2D | None, rear_extent_m: float, now: float) -> None:
        """Move the cameras of the browsers in chase and top-down (at most FOLLOW_HZ)."""
        if pose is None or now - self._last_update < 1.0 / FOLLOW_HZ:
            return
        dt = min(now - self._last_update, 0.5)
        self._last_update = now
        alpha = 1.0 - math.exp(-dt / FOLLOW_TAU_S)
        with self._lock:  # held while pushing (queued messages only): a mode chosen meanwhile is not overridden
            for view in self._views.values():
                if view.mode == "free" or view.client.camera.update_timestamp == 0.0:
                    continue  # the user's own, or a browser that has not told us its camera yet
                f = view.filtered
                if f is None:
                    f = pose
                else:
                    f = (f[0] + alpha * (pose[0] - f[0]), f[1] + alpha * (pose[1] - f[1]),
                         _wrap(f[2] + alpha * _wrap(pose[2] - f[2])))
                view.filtered = f
                cam = self._target(view.mode, f, rear_extent_m)
                last = view.pushed
                if last is not None and not (_far(cam.position, last.position, PUSH_EPS_M)
                                             or _far(cam.look_at, last.look_at, PUSH_EPS_M)
                                             or abs(cam.near - last.near) > PUSH_EPS_M):
                    continue  # still (and the legs too: the cut follows the robot's rear): leave it to the user
                view.pushed = cam
                try:
                    push_camera(view.client, cam)
                except Exception:  # noqa: BLE001 - a browser that just left, or a camera viser refuses
                    log.debug("camera of client %d not moved", view.client.client_id, exc_info=True)

    @staticmethod
    def _target(mode: ViewMode, pose: Pose2D, rear_extent_m: float) -> CameraPose:
        return top_down_camera(pose) if mode == "top-down" else chase_camera(pose, rear_extent_m)


class ViewPanel:
    """One browser's "View" folder: view mode, centre, map colouring and point size, layers.

    All of it is this browser's own, except "Clear trail", which clears the one trail that every
    browser draws."""

    def __init__(self, client: viser.ClientHandle, scene_view: SceneView, pose: Callable[[], Pose2D | None],
                 bounds: GuiBounds | None = None, order: int = 100) -> None:
        """``pose``: the robot's pose now; ``bounds``: the station's ranges for its controls (the
        point size is read through it and snapped back in the browser)."""
        gui = client.gui
        own = scene_view.client_scene(client)
        views = scene_view.views
        initial = next(label for label, mode in VIEW_LABELS.items() if mode == views.mode(client.client_id))
        with gui.add_folder("View", order=order):
            self.mode = gui.add_dropdown("Camera", tuple(VIEW_LABELS), initial_value=initial,
                                         hint="Chase and Top-down follow the robot; Free is your own orbit. "
                                              "This browser only.")
            self.centre = gui.add_button("Centre on robot", icon=viser.Icon.FOCUS_CENTERED)
            self.colour = gui.add_dropdown("Colour map by", ("Height", "Gamma"))
            self.point_size = gui.add_slider("Point size (m)", 0.005, 0.06, 0.005, own.style.point_size)
            self.layers = {layer: gui.add_checkbox(label, True) for layer, label in (
                ("map", "Map"), ("scans", "Live scans"), ("trail", "Trail"), ("gamma", "Gamma layer"),
                ("overlays", "Footprint / support"))}
            self.clear_trail = gui.add_button("Clear trail (every browser)", color="gray")
            stops = gamma_colour_scale(*GAMMA_SCALE_CPS)
            legend = " ".join(f'<span style="background:{s.hex};padding:1px 6px;border-radius:3px;color:'
                              f'{"#000" if i > len(stops) // 2 else "#fff"}">{s.label}</span>'
                              for i, s in enumerate(stops))
            gui.add_html(f'<div style="font-size:0.8em;padding:2px 0">gamma rate (counts/s, log):<br>{legend}</div>')

        def on_mode(_event) -> None:
            mode = VIEW_LABELS.get(str(self.mode.value))
            if mode is not None:  # a value outside the options (a tampered browser) changes nothing
                views.set_mode(client, mode)

        self.mode.on_update(on_mode)
        self.centre.on_click(lambda _e: views.centre(client, pose(), scene_view.rear_extent_m))
        self.colour.on_update(lambda _e: own.set_colour_by("gamma" if self.colour.value == "Gamma" else "height"))
        if bounds is not None:
            bounds.number(self.point_size)
        size = (lambda: bounds.value(self.point_size)) if bounds is not None else (lambda: float(self.point_size.value))
        self.point_size.on_update(lambda _e: own.set_point_size(size()))
        for layer, box in self.layers.items():
            box.on_update(lambda _e, layer=layer, box=box: own.set_layer_visible(layer, bool(box.value)))
        self.clear_trail.on_click(lambda _e: scene_view.clear_trail())
