"""The 3D scene: the robot, its trail and live scans, the map, the gamma layer, the source
estimate and the overlays.

What every browser shares and what is its own:

- Shared (server-scoped nodes, sent once for all): the robot, trail, live scans, gamma layer,
  source estimate, overlays and goal marker; "Clear trail" clears the one trail.
- Per browser (:class:`ClientScene`, on ``client.scene``): its copy of the map
  (:mod:`groundstation.map_upload`: its own colouring, point size and byte budget), a visibility
  switch per layer, and its camera (:mod:`groundstation.views`: chase, top-down or free). The ghost
  preview of a leg target is per browser too (:mod:`groundstation.panel`).

A layer switch is a frame at the layer's root name in the browser's own scene: viser shows a
client's real node in place of the shared scope's virtual anchor of the same name (its display
rule: real client > real broadcast > virtual client > virtual broadcast), and the shared nodes
below that name hang from it in that browser, so hiding it hides them there only.

Scene tree (odom frame, z up, floor at z = 0):

- ``/robot``: base_link pose from odom; the URDF below it (ViserUrdf), joints from joint_states;
  ``/robot/overlay/*``: footprint outline, support polygon and CoM, on the floor under the robot
- ``/trail/block_<n>``: where the robot has been, line segments in blocks (only the last re-sent)
- ``/scans/<topic>``: the latest scan of each LiDAR, float16 about the scan's centre (within 2 mm
  up to 16 m across; drawn 25 mm wide)
- ``/map/chunk_<i>_<j>_<k>/p<n>`` (per browser): the chunk's voxels in a few point clouds
- ``/gamma/readings_<n>``: each reading as a short segment along the boresight, log colour scale
- ``/gamma/source_<j>``, ``/gamma/region_<j>``: each estimated source, with its 2-sigma ellipsoid, a
  label and its 95 % region; ``/gamma/dose``: the modelled dose rate on the map's points
"""

from __future__ import annotations

import io
import logging
import math
import threading
import time

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from groundstation.map_upload import MAP_ROOT, MapStyle, MapUploader, UploadProgress
from groundstation.map_worker import SharedMap
from groundstation.mapping.colour import GAMMA_SCALE_CPS as GAMMA_RANGE_CPS
from groundstation.mapping.colour import log_colours
from groundstation.overlays import outline_segments, support_segments, yaw_wxyz
from groundstation.views import ViewController
from robot_agent.description import RobotDescription

log = logging.getLogger("mirrax.station.scene")

SCAN_RGB = {"scan_front": (255, 196, 0), "scan_top": (0, 230, 120)}
TRAIL_RGB = (80, 170, 255)
OUTLINE_RGB = (255, 140, 0)
SUPPORT_RGB = (60, 220, 90)
COM_RGB = (255, 230, 40)
TRAIL_BLOCK = 256
GAMMA_BLOCK = 256
GAMMA_SEGMENT_M = 0.25
DOSE_RANGE_USV_H = (0.1, 1.0e4)  # the dose layer's log colour scale (H*(10) rate)
POINT_SIZE_RANGE_M = (0.005, 0.06)
LAYER_ROOTS = {"map": MAP_ROOT, "scans": "/scans", "trail": "/trail", "gamma": "/gamma", "overlays": "/robot/overlay"}


def load_urdf(urdf_text: str) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(io.StringIO(urdf_text), build_scene_graph=True, load_meshes=True)


def joint_cfg(robot: ViserUrdf, joints: dict[str, float]) -> np.ndarray:
    """The actuated-joint vector of a drawn URDF from joint_states positions (missing joints 0)."""
    return np.array([joints.get(n, 0.0) for n in robot.get_actuated_joint_names()], dtype=np.float64)


class ClientScene:
    """What one browser sees beyond the shared nodes: its copy of the map and its layer switches."""

    def __init__(self, client: viser.ClientHandle, map_view: SharedMap, now: float) -> None:
        self.client = client
        self.style = MapStyle(point_size=map_view.config.voxel_size)
        self.layers = {layer: client.scene.add_frame(root, show_axes=False) for layer, root in LAYER_ROOTS.items()}
        self.map = MapUploader(client.scene, map_view, self.style)
        self.map.show_map(map_view, now)

    def set_layer_visible(self, layer: str, visible: bool) -> None:
        frame = self.layers.get(layer)
        if frame is not None:
            frame.visible = visible

    def set_colour_by(self, mode: str) -> None:
        if mode in ("height", "gamma"):
            self.map.set_colour_by(mode, time.monotonic())

    def set_point_size(self, size: float) -> None:
        if math.isfinite(size):  # and within the slider's range, whatever the browser sent
            self.map.set_point_size(min(max(size, POINT_SIZE_RANGE_M[0]), POINT_SIZE_RANGE_M[1]))


class SceneView:
    """Owns the shared scene nodes and each browser's :class:`ClientScene`; :meth:`update_*` are
    called from the render thread."""

    def __init__(self, server: viser.ViserServer, desc: RobotDescription, urdf_text: str,
                 map_view: SharedMap) -> None:
        self.server = server
        self.scene = server.scene
        self.desc = desc
        self.map = map_view
        self.views = ViewController()
        self.rear_extent_m = 0.3  # how far the robot reaches behind its centre (set with the overlays)
        self.scene.set_up_direction("+z")
        self.scene.add_grid("/floor", width=20.0, height=20.0, cell_size=0.5, section_size=1.0,
                            cell_color=(70, 74, 82), section_color=(95, 100, 110), position=(0.0, 0.0, -0.001),
                            plane_opacity=0.0, shadow_opacity=0.0)
        self.scene.add_frame("/odom", show_axes=True, axes_length=0.3, axes_radius=0.008)
        self.robot_frame = self.scene.add_frame("/robot", show_axes=False)
        self.urdf = ViserUrdf(server, load_urdf(urdf_text), root_node_name="/robot")
        self._overlay_legs: tuple[float, float] | None = None
        self._robot_state: tuple | None = None
        self.drawn_joints: dict[str, float] = {}
        self._clients: dict[int, ClientScene] = {}
        self._clients_lock = threading.Lock()
        self._trail: list[tuple[float, float]] = []
        self._trail_blocks: list = []
        self._gamma_drawn = 0
        self._gamma_blocks: list = []
        self._estimate_seq = 0
        self._sources_drawn = 0
        self._scan_stamps: dict[str, float] = {}
        self._scan_nodes: dict[str, object] = {}
        self.goal_node = None
        server.on_client_connect(self.client_scene)
        server.on_client_disconnect(self._forget_client)

    # -- browsers -------------------------------------------------------------------------------

    def client_scene(self, client: viser.ClientHandle) -> ClientScene:
        """This browser's own part of the scene (made on first use: connect callbacks run in any order)."""
        with self._clients_lock:
            own = self._clients.get(client.client_id)
            if own is None:
                own = self._clients[client.client_id] = ClientScene(client, self.map, time.monotonic())
                self.views.add(client)
            return own

    def _forget_client(self, client: viser.ClientHandle) -> None:
        with self._clients_lock:
            own = self._clients.pop(client.client_id, None)
        if own is not None:
            own.map.close()  # nothing more for a browser that has gone
        self.views.forget(client.client_id)

    def client_scenes(self) -> list[ClientScene]:
        with self._clients_lock:
            return list(self._clients.values())

    @property
    def chunks(self) -> UploadProgress:
        """The map chunks of the browser most behind (drawn and pending), for the status text."""
        return max((c.map.progress() for c in self.client_scenes()), key=lambda p: len(p.pending),
                   default=UploadProgress())

    # -- robot --------------------------------------------------------------------------------

    def update_robot(self, pose: tuple[float, float, float] | None, joints: dict[str, float]) -> None:
        self.views.update(pose, self.rear_extent_m, time.monotonic())  # the cameras that follow the robot
        if pose is None:
            return
        x, y, th = pose
        state = (round(x, 4), round(y, 4), round(th, 4), tuple(round(joints.get(n, 0.0), 3) for n in sorted(joints)))
        if state == self._robot_state:
            return
        self._robot_state = state
        self.robot_frame.position = (x, y, self.desc.geometry.wheel_radius)
        self.robot_frame.wxyz = yaw_wxyz(th)
        self.urdf.update_cfg(joint_cfg(self.urdf, joints))
        self.drawn_joints = dict(joints)
        self._update_trail(x, y)
        legs = (joints.get("leg_1", 0.0), joints.get("leg_2", 0.0))
        drawn = self._overlay_legs
        if drawn is None or max(abs(legs[0] - drawn[0]), abs(legs[1] - drawn[1])) > math.radians(0.5):
            self._overlay_legs = legs
            self._draw_overlays(*legs)

    def _draw_overlays(self, phi1: float, phi2: float) -> None:
        z = -self.desc.geometry.wheel_radius + 0.004
        outline = outline_segments(self.desc, phi1, phi2, z)
        self.rear_extent_m = max(0.0, -float(outline[..., 0].min()))
        self.scene.add_line_segments("/robot/overlay/footprint", outline, OUTLINE_RGB, thickness=2.0,
                                     thickness_units="screen")
        seg, com, _margin = support_segments(self.desc, phi1, phi2, z + 0.002)
        self.scene.add_line_segments("/robot/overlay/support", seg, SUPPORT_RGB, thickness=3.0,
                                     thickness_units="screen")
        self.scene.add_icosphere("/robot/overlay/com", radius=0.02, color=COM_RGB, position=(com[0], com[1], z + 0.01),
                                 cast_shadow=False)

    def _update_trail(self, x: float, y: float) -> None:
        if self._trail and math.hypot(x - self._trail[-1][0], y - self._trail[-1][1]) < 0.02:
            return
        self._trail.append((x, y))
        n = len(self._trail)
        if n < 2:
            return
        block = (n - 2) // TRAIL_BLOCK
        start = block * TRAIL_BLOCK
        pts = np.array(self._trail[start:], dtype=np.float32)
        seg = np.stack((np.column_stack((pts[:-1], np.full(len(pts) - 1, 0.003))),
                        np.column_stack((pts[1:], np.full(len(pts) - 1, 0.003)))), axis=1)
        handle = self.scene.add_line_segments(f"/trail/block_{block}", seg, TRAIL_RGB, thickness=3.0,
                                              thickness_units="screen")
        if block < len(self._trail_blocks):
            self._trail_blocks[block] = handle
        else:
            self._trail_blocks.append(handle)

    def clear_trail(self) -> None:
        for h in self._trail_blocks:
            h.remove()
        self._trail_blocks = []
        self._trail = self._trail[-1:]

    def set_trail(self, points: list[tuple[float, float]]) -> None:
        """Redraw the whole trail from ``points`` (review mode: after a jump in time)."""
        for h in self._trail_blocks:
            h.remove()
        self._trail_blocks = []
        self._trail = [(float(x), float(y)) for x, y in points]
        n = len(self._trail)
        if n < 2:
            return
        for block in range((n - 2) // TRAIL_BLOCK + 1):  # the same blocks _update_trail makes
            start = block * TRAIL_BLOCK
            pts = np.array(self._trail[start:start + TRAIL_BLOCK + 1], dtype=np.float32)
            seg = np.stack((np.column_stack((pts[:-1], np.full(len(pts) - 1, 0.003))),
                            np.column_stack((pts[1:], np.full(len(pts) - 1, 0.003)))), axis=1)
            self._trail_blocks.append(self.scene.add_line_segments(
                f"/trail/block_{block}", seg, TRAIL_RGB, thickness=3.0, thickness_units="screen"))

    def reset_map(self, map_view: SharedMap) -> None:
        """Show another map (review mode: rebuilt for an earlier time): every chunk is redrawn,
        chunks it does not have are removed, and the scans and gamma layer restart."""
        self.map = map_view
        map_view.take_dirty()  # every browser redraws all of it below
        now = time.monotonic()
        for own in self.client_scenes():
            own.map.show_map(map_view, now)
        for h in self._scan_nodes.values():
            h.remove()
        self._scan_nodes = {}
        self._scan_stamps = {}
        for h in self._gamma_blocks:
            h.remove()
        self._gamma_blocks = []
        self._gamma_drawn = 0
        self._estimate_seq = 0
        self._remove_sources(0)
        self._remove_nodes(("/gamma/dose",))

    # -- scans and map --------------------------------------------------------------------------

    def update_scans(self) -> None:
        for topic in ("scan_front", "scan_top"):
            live = self.map.live_scan(topic)
            if live is None or self._scan_stamps.get(topic) == live.stamp or len(live.points) == 0:
                continue
            self._scan_stamps[topic] = live.stamp
            points = live.points[np.isfinite(live.points).all(axis=1)]
            if len(points) == 0:
                continue
            # float16 about the scan's centre: half the bytes of float32, within 2 mm up to 16 m across
            centre = np.round((points.min(axis=0) + points.max(axis=0)) / 2.0, 2).astype(np.float64)
            self._scan_nodes[topic] = self.scene.add_point_cloud(
                f"/scans/{topic}", (points - centre).astype(np.float16), SCAN_RGB[topic], point_size=0.025,
                point_shape="circle", precision="float16", point_shading="flat", position=tuple(centre))

    def update_map(self, budget_bytes: int) -> int:
        """Bring every browser's map up to date, each within ``budget_bytes`` this round; returns
        the bytes sent to all of them."""
        now = time.monotonic()
        changed = self.map.take_dirty()
        sent = 0
        for own in self.client_scenes():
            uploader = own.map
            uploader.mark(changed, now)
            sent += uploader.run(budget_bytes, now)
        return sent

    # -- gamma ----------------------------------------------------------------------------------

    def update_gamma(self) -> None:
        block = self._gamma_drawn // GAMMA_BLOCK
        start = block * GAMMA_BLOCK
        pos, bore, rates = self.map.gamma_since(start)
        if len(rates) == 0 or start + len(rates) == self._gamma_drawn:
            return
        while len(rates) > 0:
            take = min(GAMMA_BLOCK, len(rates))
            p, b, r = pos[:take], bore[:take], rates[:take]
            seg = np.stack((p, p + b * GAMMA_SEGMENT_M), axis=1).astype(np.float32)
            cols = log_colours(r, *GAMMA_RANGE_CPS)
            cols = np.repeat(cols[:, None, :], 2, axis=1)
            handle = self.scene.add_line_segments(f"/gamma/readings_{block}", seg, cols, thickness=4.0,
                                                  thickness_units="screen")
            if block < len(self._gamma_blocks):
                self._gamma_blocks[block] = handle
            else:
                self._gamma_blocks.append(handle)
            self._gamma_drawn = block * GAMMA_BLOCK + take
            pos, bore, rates = pos[take:], bore[take:], rates[take:]
            block += 1

    def update_estimate(self) -> None:
        seq = self.map.estimate_seq  # before the estimate: a newer one than seq is only drawn twice
        est = self.map.estimate
        if est is None or seq == self._estimate_seq:
            return
        self._estimate_seq = seq
        # one node tree per source, /gamma/source_<j> and /gamma/region_<j>; the ones past the count go
        for j, src in enumerate(est.sources):
            p = tuple(float(v) for v in src.position)
            std = np.maximum(np.asarray(src.std_xyz, dtype=np.float64), 0.01)
            node = f"/gamma/source_{j}"
            self.scene.add_icosphere(node, radius=0.05, color=(255, 40, 40), position=p, cast_shadow=False)
            self.scene.add_icosphere(f"{node}/sigma", radius=1.0, scale=tuple(2.0 * std), color=(255, 60, 60),
                                     opacity=0.22, cast_shadow=False, receive_shadow=False)
            self.scene.add_label(f"{node}/label", f"source {j + 1}: {_activity(src.activity_bq)}  "
                                 f"±{2 * std.max():.2f} m (2σ)" + ("" if est.attenuation else " (free space)"),
                                 position=(0.0, 0.0, 0.12), anchor="bottom-center")
            if len(src.region_points) > 0:
                self.scene.add_point_cloud(f"/gamma/region_{j}", np.asarray(src.region_points, dtype=np.float32),
                                           (255, 80, 80), point_size=0.03, point_shape="circle",
                                           precision="float32", point_shading="flat")
        self._remove_sources(len(est.sources))
        if est.dose_points is not None and len(est.dose_points) > 0:
            self.scene.add_point_cloud("/gamma/dose", np.asarray(est.dose_points, dtype=np.float32),
                                       log_colours(est.dose_usv_h, *DOSE_RANGE_USV_H), point_size=0.04,
                                       precision="float32", point_shading="flat")
        else:
            self._remove_nodes(("/gamma/dose",))

    def _remove_sources(self, keep: int) -> None:
        while self._sources_drawn > keep:
            self._sources_drawn -= 1
            self._remove_nodes((f"/gamma/source_{self._sources_drawn}", f"/gamma/region_{self._sources_drawn}"))
        self._sources_drawn = keep

    def _remove_nodes(self, names: tuple[str, ...]) -> None:
        for name in names:
            h = self.scene.get_handle_by_name(name)
            if h is not None:
                h.remove()

    # -- goal marker ----------------------------------------------------------------------------

    def show_goal(self, x: float, y: float) -> None:
        self.goal_node = self.scene.add_cylinder("/goal", radius=0.06, height=0.01, color=(80, 170, 255),
                                                 position=(x, y, 0.005), opacity=0.8, cast_shadow=False)
        self.scene.add_label("/goal/label", "goal", position=(0.0, 0.0, 0.05), anchor="bottom-center")
        self._goal_xy = (x, y)

    def clear_goal(self) -> None:
        if self.goal_node is not None:
            self.goal_node.remove()
            self.goal_node = None

    def update_goal(self, pose: tuple[float, float, float] | None) -> None:
        if (self.goal_node is not None and pose is not None
                and math.hypot(pose[0] - self._goal_xy[0], pose[1] - self._goal_xy[1]) < 0.05):
            self.clear_goal()


def _activity(bq: float) -> str:
    for unit, scale in (("GBq", 1e9), ("MBq", 1e6), ("kBq", 1e3)):
        if bq >= scale:
            return f"{bq / scale:.3g} {unit}"
    return f"{bq:.3g} Bq"
