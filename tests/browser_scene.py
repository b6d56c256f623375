"""What a browser holds of a scene: a stand-in for viser's SceneApi that applies each add and
remove as viser's client does (by name; removing a node removes the nodes below it), and what the
station's real websocket frames say, decoded (:func:`decode_frames`), into the same shape."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class HeldNode:
    kind: str  # "frame" or "points"
    position: np.ndarray
    points: np.ndarray | None = None  # local, as sent (float16 or float32)
    colours: np.ndarray | None = None  # (N, 3) or (3,) uint8
    point_size: float = 0.0
    visible: bool = True


class _Handle:
    def __init__(self, scene: BrowserScene, name: str) -> None:
        self._scene = scene
        self.name = name

    def remove(self) -> None:
        self._scene.remove(self.name)

    @property
    def point_size(self) -> float:
        return self._scene.nodes[self.name].point_size

    @point_size.setter
    def point_size(self, size: float) -> None:
        self._scene.nodes[self.name].point_size = size

    @property
    def visible(self) -> bool:
        return self._scene.nodes[self.name].visible

    @visible.setter
    def visible(self, visible: bool) -> None:
        self._scene.nodes[self.name].visible = visible


@dataclass
class BrowserScene:
    """The scene one browser holds, fed through the calls the station makes on ``client.scene``."""

    nodes: dict[str, HeldNode] = field(default_factory=dict)
    point_bytes: int = 0  # point and colour payload sent

    def add_frame(self, name: str, show_axes: bool = True, position: Any = (0.0, 0.0, 0.0), **_: Any) -> _Handle:
        self.nodes[name] = HeldNode("frame", np.asarray(position, dtype=np.float64))
        return _Handle(self, name)

    def add_point_cloud(self, name: str, points: np.ndarray, colors: Any, *, point_size: float = 0.1,
                        precision: str = "float16", position: Any = (0.0, 0.0, 0.0), visible: bool = True,
                        **_: Any) -> _Handle:
        pts = np.asarray(points, dtype=np.float16 if precision == "float16" else np.float32)  # as viser casts
        cols = np.asarray(colors, dtype=np.uint8)
        self.nodes[name] = HeldNode("points", np.asarray(position, dtype=np.float64), pts, cols, point_size,
                                    visible)
        self.point_bytes += pts.nbytes + cols.nbytes
        return _Handle(self, name)

    def remove(self, name: str) -> None:
        for n in [n for n in self.nodes if n == name or n.startswith(name + "/")]:
            del self.nodes[n]

    def world_position(self, name: str) -> np.ndarray:
        """The node's position in the scene: its own plus its ancestors' (frames here never rotate)."""
        parts = name.split("/")
        total = np.zeros(3)
        for i in range(2, len(parts) + 1):
            node = self.nodes.get("/".join(parts[:i]))
            if node is not None:
                total = total + node.position
        return total

    def points_under(self, root: str) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) float64 positions and (N, 3) uint8 colours of every point below ``root``."""
        pts, cols = [], []
        for name, node in self.nodes.items():
            if node.kind != "points" or not name.startswith(root + "/"):
                continue
            p = node.points.astype(np.float64) + self.world_position(name)
            c = node.colours if node.colours.ndim == 2 else np.broadcast_to(node.colours, (len(p), 3))
            pts.append(p)
            cols.append(c)
        if not pts:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
        return np.concatenate(pts), np.concatenate(cols)

    def count_under(self, root: str, kind: str = "points") -> int:
        return sum(1 for n, node in self.nodes.items() if node.kind == kind and n.startswith(root + "/"))


def _array(buffers: list[memoryview], placeholder: dict) -> np.ndarray:
    return np.frombuffer(buffers[placeholder["__binary_index"]], dtype=np.dtype(placeholder["dtype"]))


def decode_frames(frames: list[bytes], scene: BrowserScene | None = None) -> BrowserScene:
    """Apply the scene messages of a websocket connection's frames, in order, to ``scene`` (a new
    one if None) and return it (viser 1.1 wire: two little-endian uint64 sizes, zstd msgpack, then
    the 8-byte aligned binary buffers its placeholders index)."""
    import msgspec
    import zstandard

    scene = BrowserScene() if scene is None else scene
    dctx = zstandard.ZstdDecompressor()
    for frame in frames:
        inner_len = int.from_bytes(frame[:8], "little")
        comp_len = int.from_bytes(frame[8:16], "little")
        inner = msgspec.msgpack.decode(dctx.decompress(frame[16:16 + comp_len], max_output_size=inner_len))
        buffers: list[memoryview] = []
        offset = 16 + comp_len
        view = memoryview(frame)
        for n in inner["binaryBufferLengths"]:
            offset += (8 - offset % 8) % 8
            buffers.append(view[offset:offset + n])
            offset += n

        for msg in inner["messages"]:
            kind, name = msg["type"], msg.get("name")
            # A created node starts at the origin; its SetPositionMessage follows it.
            if kind == "FrameMessage":
                scene.nodes[name] = HeldNode("frame", np.zeros(3))
            elif kind == "PointCloudMessage":
                props = msg["props"]
                pts = _array(buffers, props["points"]).reshape(-1, 3)
                cols = _array(buffers, props["colors"])
                cols = cols.reshape(-1, 3) if cols.size != 3 else cols
                scene.nodes[name] = HeldNode("points", np.zeros(3), pts, cols, props["point_size"])
                scene.point_bytes += pts.nbytes + cols.nbytes
            elif kind == "SetPositionMessage" and name in scene.nodes:
                scene.nodes[name].position = np.asarray(msg["position"], dtype=np.float64)
            elif kind == "RemoveSceneNodeMessage":
                scene.nodes.pop(name, None)  # the server sends one per node of the subtree
    return scene


class WireTap:
    """Every websocket message the station sends to the browsers on ``port``, per connection in
    the order they connected, with the time it was sent. viser's browser client keeps its websocket
    in a Web Worker that page events do not see, so this wraps the server side's
    ``ServerConnection.send`` (the gateway's connections to the browsers on ``port``; viser's own,
    behind the gateway, are on another port and not counted twice). The input page's websocket is
    counted apart (``input_bytes``)."""

    INPUT_PATH = "/mirrax/input/"

    def __init__(self, port: int) -> None:
        import threading

        self.port = port
        self.lock = threading.Lock()
        self.frames: dict[int, list[tuple[float, bytes]]] = {}
        self.order: list[int] = []
        self.input_bytes = 0
        self._original: Any = None

    def __enter__(self) -> WireTap:
        import time

        from websockets.asyncio.server import ServerConnection

        original = self._original = ServerConnection.send
        tap = self

        async def send(conn: Any, message: Any, *args: Any, **kwargs: Any) -> Any:
            try:
                local_port = conn.local_address[1]
                path = conn.request.path if conn.request is not None else ""
            except Exception:  # noqa: BLE001 - a closing connection: not counted
                local_port, path = None, ""
            if local_port == tap.port:
                with tap.lock:
                    if path.startswith(tap.INPUT_PATH):
                        tap.input_bytes += len(message)
                    elif isinstance(message, (bytes, bytearray, memoryview)):
                        key = id(conn)
                        if key not in tap.frames:
                            tap.frames[key] = []
                            tap.order.append(key)
                        tap.frames[key].append((time.monotonic(), bytes(message)))
            return await original(conn, message, *args, **kwargs)

        ServerConnection.send = send
        return self

    def __exit__(self, *exc: Any) -> None:
        from websockets.asyncio.server import ServerConnection

        ServerConnection.send = self._original

    def browser(self, index: int) -> list[tuple[float, bytes]]:
        """The frames of the ``index``-th browser to connect (a copy)."""
        with self.lock:
            return list(self.frames[self.order[index]]) if index < len(self.order) else []

    def bytes_between(self, index: int, t0: float, t1: float) -> int:
        return sum(len(f) for t, f in self.browser(index) if t0 <= t < t1)


def map_mismatch(scene: BrowserScene, shared: Any, style: Any) -> str | None:
    """Why what ``scene`` holds under /map is not the map (``shared``, a SharedMap) voxel for
    voxel, at each voxel's centre and in its colour; None when it is."""
    from groundstation.map_upload import map_colours

    held, colours = scene.points_under("/map")
    with shared.lock:
        vm = shared.map.voxels
        keys = vm.chunk_keys()
        want = [vm.chunk_points(k) for k in keys]
        values = [vm.chunk_values(k) for k in keys]
    voxel = vm.voxel_size
    want_pts = np.concatenate(want) if want else np.zeros((0, 3), np.float32)
    want_values = None
    if any(v is not None for v in values):
        want_values = np.concatenate([v if v is not None else np.full(len(p), np.nan, np.float32)
                                      for p, v in zip(want, values)])
    want_colours = map_colours(want_pts, want_values, style)
    idx = np.floor(held / voxel).astype(np.int64)
    if len(np.unique(idx, axis=0)) != len(idx):
        return f"{len(idx) - len(np.unique(idx, axis=0))} voxels held twice"
    if len(idx) != len(want_pts):
        return f"holds {len(idx)} voxels, the map has {len(want_pts)}"
    want_idx = np.floor(want_pts.astype(np.float64) / voxel).astype(np.int64)
    a, b = np.lexsort(idx.T[::-1]), np.lexsort(want_idx.T[::-1])
    if not np.array_equal(idx[a], want_idx[b]):
        return f"{int(np.any(idx[a] != want_idx[b], axis=1).sum())} voxels are not the map's"
    off = float(np.abs(held[a] - want_pts[b]).max(initial=0.0))
    if off > 5e-4:
        return f"drawn {off * 1000:.2f} mm off a voxel centre"
    wrong = int(np.any(colours[a] != want_colours[b], axis=1).sum())
    return f"{wrong} voxels in the wrong colour" if wrong else None


def bytes_by_layer(frames: list[bytes]) -> dict[str, int]:
    """Bytes of ``frames`` by what they carry: each message's binary payload under its node's
    top-level name ("/map", "/scans", ...; GUI and camera messages under their type), and the
    compressed msgpack of all messages under "(message headers)"."""
    import msgspec
    import zstandard

    dctx = zstandard.ZstdDecompressor()
    out: dict[str, int] = {}
    for frame in frames:
        inner_len = int.from_bytes(frame[:8], "little")
        comp_len = int.from_bytes(frame[8:16], "little")
        out["(message headers)"] = out.get("(message headers)", 0) + 16 + comp_len
        inner = msgspec.msgpack.decode(dctx.decompress(frame[16:16 + comp_len], max_output_size=inner_len))
        lengths = inner["binaryBufferLengths"]
        out["(alignment)"] = out.get("(alignment)", 0) + len(frame) - 16 - comp_len - sum(lengths)
        for msg in inner["messages"]:
            found: list[int] = []
            _placeholders(msg, found)
            if not found:
                continue
            name = msg.get("name")
            key = "/" + name.split("/")[1] if isinstance(name, str) and name.count("/") >= 1 else msg["type"]
            out[key] = out.get(key, 0) + sum(lengths[i] for i in found)
    return out


def _placeholders(obj: Any, found: list[int]) -> None:
    if isinstance(obj, dict):
        if "__binary_index" in obj:
            found.append(obj["__binary_index"])
            return
        for v in obj.values():
            _placeholders(v, found)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            _placeholders(v, found)
