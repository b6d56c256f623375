"""The shared 3D scene: the robot, its trail and live scans, the map in chunks, the gamma layer,
the source estimate and the overlays. Every browser sees the same scene (server-scoped nodes);
only the ghost preview of a leg target is per browser (see :mod:`groundstation.panel`).

Scene tree (odom frame, z up, floor at z = 0):

- ``/robot``: base_link pose from odom; the URDF below it (ViserUrdf), joints from joint_states;
  ``/robot/overlay/*``: footprint outline, support polygon and CoM, on the floor under the robot
- ``/trail/block_<n>``: where the robot has been, line segments in blocks (only the last re-sent)
- ``/scans/<topic>``: the latest scan of each LiDAR
- ``/map/chunk_<i>_<j>_<k>``: one point cloud per map chunk, sent only when the chunk changed,
  positioned at the chunk's corner (so float16 positions keep sub-millimetre precision)
- ``/gamma/readings_<n>``: each reading as a short segment along the boresight, log colour scale
- ``/gamma/source``: the estimate, with its 2-sigma ellipsoid and a label
"""

from __future__ import annotations

import io
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from groundstation.map_worker import SharedMap
from groundstation.mapping.colour import GAMMA_SCALE_CPS as GAMMA_RANGE_CPS
from groundstation.mapping.colour import height_colours, log_colours
from groundstation.overlays import outline_segments, support_segments, yaw_wxyz
from robot_agent.description import RobotDescription

log = logging.getLogger("mirrax.station.scene")

NO_VALUE_RGB = (110, 110, 118)  # map voxels that no gamma reading looked at
SCAN_RGB = {"scan_front": (255, 196, 0), "scan_top": (0, 230, 120)}
TRAIL_RGB = (80, 170, 255)
OUTLINE_RGB = (255, 140, 0)
SUPPORT_RGB = (60, 220, 90)
COM_RGB = (255, 230, 40)
TRAIL_BLOCK = 256
GAMMA_BLOCK = 256
GAMMA_SEGMENT_M = 0.25


def load_urdf(urdf_text: str) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(io.StringIO(urdf_text), build_scene_graph=True, load_meshes=True)


def joint_cfg(robot: ViserUrdf, joints: dict[str, float]) -> np.ndarray:
    """The actuated-joint vector of a drawn URDF from joint_states positions (missing joints 0)."""
    return np.array([joints.get(n, 0.0) for n in robot.get_actuated_joint_names()], dtype=np.float64)


def chunk_node_name(key) -> str:
    return "/map/chunk_" + "_".join(f"m{-int(v)}" if int(v) < 0 else str(int(v)) for v in key)


@dataclass
class ViewSettings:
    colour_by: str = "height"  # or "gamma"
    z_min: float = 0.0
    z_max: float = 2.5
    point_size: float = 0.02
    show_map: bool = True
    show_scans: bool = True
    show_trail: bool = True
    show_gamma: bool = True
    show_overlays: bool = True


class ChunkUploader:
    """Sends dirty map chunks to the browsers within a byte budget per round, oldest first."""

    def __init__(self, scene: viser.SceneApi, map_view: SharedMap, view: ViewSettings) -> None:
        self.scene = scene
        self.map = map_view
        self.view = view
        self.pending: OrderedDict = OrderedDict()
        self.nodes: dict = {}
        self.points_shown = 0
        self._sizes: dict = {}
        self.bytes_sent = 0
        self.chunks_sent = 0

    def mark(self, keys) -> None:
        for k in keys:
            self.pending[k] = None

    def redraw_all(self) -> None:
        self.mark(self.map.all_chunks())

    def show_map(self, map_view: SharedMap) -> None:
        """Draw another map from now on: its chunks are all redrawn, the ones it lacks removed."""
        self.map = map_view
        keep = map_view.all_chunks()
        for key in [k for k in self.nodes if k not in keep]:
            self.nodes.pop(key).remove()
            self.points_shown -= self._sizes.pop(key, 0)
        self.pending.clear()
        map_view.take_dirty()
        self.mark(sorted(keep))

    def run(self, budget_bytes: int) -> int:
        sent = 0
        while self.pending and sent < budget_bytes:
            key = next(iter(self.pending))
            got = self.map.chunk(key)
            if got is None:
                break  # the map is busy: next round
            self.pending.pop(key)
            points, values = got
            sent += self._send(key, points, values)
        self.bytes_sent += sent
        return sent

    def _colours(self, points: np.ndarray, values: np.ndarray | None) -> np.ndarray:
        v = self.view
        if v.colour_by == "gamma":
            cols = np.empty((len(points), 3), dtype=np.uint8)
            cols[:] = NO_VALUE_RGB
            if values is not None:
                ok = np.isfinite(values)
                if ok.any():
                    cols[ok] = log_colours(values[ok], *GAMMA_RANGE_CPS)
            return cols
        return height_colours(points[:, 2], v.z_min, v.z_max)

    def _send(self, key, points: np.ndarray, values: np.ndarray | None) -> int:
        name = chunk_node_name(key)
        old = self.nodes.pop(key, None)
        self.points_shown -= self._sizes.pop(key, 0)
        if len(points) == 0:
            if old is not None:
                old.remove()
            return 0
        size = self.map.chunk_size
        origin = np.floor(points[0] / size) * size
        local = (points - origin).astype(np.float16)
        cols = self._colours(points, values)
        self.nodes[key] = self.scene.add_point_cloud(
            name, local, cols, point_size=self.view.point_size, point_shape="square", precision="float16",
            point_shading="flat", position=tuple(origin), visible=self.view.show_map,
        )
        self._sizes[key] = len(points)
        self.points_shown += len(points)
        self.chunks_sent += 1
        return local.nbytes + cols.nbytes

    def set_visible(self, visible: bool) -> None:
        for node in self.nodes.values():
            node.visible = visible


class SceneView:
    """Owns the server-scoped scene nodes; :meth:`update_*` are called from the render thread."""

    def __init__(self, server: viser.ViserServer, desc: RobotDescription, urdf_text: str,
                 map_view: SharedMap) -> None:
        self.server = server
        self.scene = server.scene
        self.desc = desc
        self.map = map_view
        self.view = ViewSettings(point_size=map_view.config.voxel_size)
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
        self.chunks = ChunkUploader(self.scene, map_view, self.view)
        self._trail: list[tuple[float, float]] = []
        self._trail_blocks: list = []
        self._gamma_drawn = 0
        self._gamma_blocks: list = []
        self._estimate_seq = 0
        self._scan_stamps: dict[str, float] = {}
        self._scan_nodes: dict[str, object] = {}
        self.goal_node = None

    # -- robot --------------------------------------------------------------------------------

    def update_robot(self, pose: tuple[float, float, float] | None, joints: dict[str, float]) -> None:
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
        vis = self.view.show_overlays
        self.scene.add_line_segments("/robot/overlay/footprint", outline_segments(self.desc, phi1, phi2, z),
                                     OUTLINE_RGB, thickness=2.0, thickness_units="screen", visible=vis)
        seg, com, _margin = support_segments(self.desc, phi1, phi2, z + 0.002)
        self.scene.add_line_segments("/robot/overlay/support", seg, SUPPORT_RGB, thickness=3.0,
                                     thickness_units="screen", visible=vis)
        self.scene.add_icosphere("/robot/overlay/com", radius=0.02, color=COM_RGB, position=(com[0], com[1], z + 0.01),
                                 visible=vis, cast_shadow=False)

    def set_overlays_visible(self, visible: bool) -> None:
        self.view.show_overlays = visible
        for name in ("footprint", "support", "com"):
            h = self.scene.get_handle_by_name(f"/robot/overlay/{name}")
            if h is not None:
                h.visible = visible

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
                                              thickness_units="screen", visible=self.view.show_trail)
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
                f"/trail/block_{block}", seg, TRAIL_RGB, thickness=3.0, thickness_units="screen",
                visible=self.view.show_trail))

    def reset_map(self, map_view: SharedMap) -> None:
        """Show another map (review mode: rebuilt for an earlier time): every chunk is redrawn,
        chunks it does not have are removed, and the scans and gamma layer restart."""
        self.map = map_view
        self.chunks.show_map(map_view)
        for h in self._scan_nodes.values():
            h.remove()
        self._scan_nodes = {}
        self._scan_stamps = {}
        for h in self._gamma_blocks:
            h.remove()
        self._gamma_blocks = []
        self._gamma_drawn = 0
        self._estimate_seq = 0
        for name in ("/gamma/source", "/gamma/region"):
            h = self.scene.get_handle_by_name(name)
            if h is not None:
                h.remove()

    def set_trail_visible(self, visible: bool) -> None:
        self.view.show_trail = visible
        for h in self._trail_blocks:
            h.visible = visible

    # -- scans and map --------------------------------------------------------------------------

    def update_scans(self) -> None:
        for topic in ("scan_front", "scan_top"):
            live = self.map.live_scan(topic)
            if live is None or self._scan_stamps.get(topic) == live.stamp or len(live.points) == 0:
                continue
            self._scan_stamps[topic] = live.stamp
            self._scan_nodes[topic] = self.scene.add_point_cloud(
                f"/scans/{topic}", live.points.astype(np.float32), SCAN_RGB[topic], point_size=0.025,
                point_shape="circle", precision="float32", point_shading="flat", visible=self.view.show_scans)

    def set_scans_visible(self, visible: bool) -> None:
        self.view.show_scans = visible
        for h in self._scan_nodes.values():
            h.visible = visible

    def update_map(self, budget_bytes: int) -> int:
        self.chunks.mark(self.map.take_dirty())
        return self.chunks.run(budget_bytes)

    def set_colour_by(self, mode: str) -> None:
        if mode != self.view.colour_by:
            self.view.colour_by = mode
            self.chunks.redraw_all()

    def set_point_size(self, size: float) -> None:
        self.view.point_size = size
        for h in self.chunks.nodes.values():
            h.point_size = size

    def set_map_visible(self, visible: bool) -> None:
        self.view.show_map = visible
        self.chunks.set_visible(visible)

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
                                                  thickness_units="screen", visible=self.view.show_gamma)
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
        p = tuple(float(v) for v in est.position)
        std = np.maximum(np.asarray(est.std_xyz, dtype=np.float64), 0.01)
        vis = self.view.show_gamma
        self.scene.add_icosphere("/gamma/source", radius=0.05, color=(255, 40, 40), position=p, visible=vis,
                                 cast_shadow=False)
        self.scene.add_icosphere("/gamma/source/sigma", radius=1.0, scale=tuple(2.0 * std), color=(255, 60, 60),
                                 opacity=0.22, visible=vis, cast_shadow=False, receive_shadow=False)
        self.scene.add_label("/gamma/source/label", f"source {_activity(est.activity_bq)}  ±{2 * std.max():.2f} m (2σ)",
                             position=(0.0, 0.0, 0.12), visible=vis, anchor="bottom-center")
        region = getattr(est, "region_points", None)
        if region is not None and len(region) > 0:
            self.scene.add_point_cloud("/gamma/region", np.asarray(region, dtype=np.float32), (255, 80, 80),
                                       point_size=0.03, point_shape="circle", precision="float32",
                                       point_shading="flat", visible=vis)

    def set_gamma_visible(self, visible: bool) -> None:
        self.view.show_gamma = visible
        for h in self._gamma_blocks:
            h.visible = visible
        for name in ("/gamma/source", "/gamma/region"):
            h = self.scene.get_handle_by_name(name)
            if h is not None:
                h.visible = visible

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
