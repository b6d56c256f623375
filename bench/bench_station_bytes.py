"""Bytes the ground station sends to one browser per second while the robot sweeps its LiDAR, as a
multiple of the new LiDAR points' own bytes; the map sent as deltas against the whole-chunk
re-sends it replaced (issue 11), both in the same run.

Runs the simulated agent and the station in this process (as ``mirrax demo`` does) and two real
headless Chromium pages on it: the first ("before") is given the station's old map upload, every
changed chunk re-sent whole (:class:`WholeChunkUploader`, kept here for the comparison), the
second ("after") the station's own (:mod:`groundstation.map_upload`). A stop-and-scan pan sweep
(cmd_scan) runs across the cell, back and forth; after a warm-up, each browser's websocket bytes
are counted for a window (on the station's side: viser's client keeps its socket in a Web Worker),
and by what they carry. A point's own bytes: 9, float16 xyz + rgb. Then the sweep stops, the
uploads settle, and each browser's frames are decoded into the map it holds, which must be the
station's map voxel for voxel and colour for colour.

    .venv/bin/python bench/bench_station_bytes.py [--seconds 10] [--warmup 4] [--colour height|gamma]
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections import OrderedDict
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from browser_scene import WireTap, bytes_by_layer, decode_frames, map_mismatch  # noqa: E402  (the tests' helpers)
from e2e import wait_until  # noqa: E402

from groundstation.map_upload import MapStyle, UploadProgress, chunk_node_name, map_colours  # noqa: E402
from groundstation.map_worker import SharedMap  # noqa: E402
from mirrax.commands.agent import build_agent  # noqa: E402
from mirrax.commands.station import start_station  # noqa: E402
from robot_agent.wire import messages as m  # noqa: E402
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port  # noqa: E402

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
POINT_BYTES = 9  # float16 xyz + rgb


class WholeChunkUploader:
    """The map upload before issue 11: a changed chunk is re-sent whole, one point cloud a chunk
    (float16 about its corner, uint8 colours), oldest first within the byte budget."""

    def __init__(self, scene, map_view: SharedMap, style: MapStyle) -> None:
        self.scene, self.map, self.style = scene, map_view, style
        self.pending: OrderedDict = OrderedDict()
        self.nodes: dict = {}
        self.bytes_sent = 0
        self._lock = threading.Lock()

    def mark(self, keys, now: float) -> None:
        with self._lock:
            for k in keys:
                self.pending[k] = None

    def run(self, budget_bytes: int, now: float, *, flush: bool = False) -> int:
        sent = 0
        with self._lock:
            while self.pending and sent < budget_bytes:
                key = next(iter(self.pending))
                got = self.map.chunk(key)
                if got is None:
                    break
                self.pending.pop(key)
                points, values = got
                old = self.nodes.pop(key, None)
                if len(points) == 0:
                    if old is not None:
                        old.remove()
                    continue
                origin = np.floor(points[0] / self.map.chunk_size) * self.map.chunk_size
                local = (points - origin).astype(np.float16)
                cols = map_colours(points, values, self.style)
                self.nodes[key] = self.scene.add_point_cloud(
                    chunk_node_name(key).replace("/chunk_", "/whole_"), local, cols, point_size=self.style.point_size,
                    point_shape="square", precision="float16", point_shading="flat", position=tuple(origin))
                sent += local.nbytes + cols.nbytes
            self.bytes_sent += sent
        return sent

    def progress(self) -> UploadProgress:
        with self._lock:
            return UploadProgress(frozenset(self.nodes), frozenset(self.pending))

    def close(self) -> None:
        with self._lock:
            self.pending.clear()
            self.nodes.clear()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=4.0)
    ap.add_argument("--colour", choices=("height", "gamma"), default="height", help="both browsers colour the map by")
    opts = ap.parse_args()
    from playwright.sync_api import sync_playwright

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    wire = Bus.open(ZenohOptions.agent(listen=[endpoint]), "mirrax")
    agent = build_agent(argparse.Namespace(sim=True, servos=None, world=None, description=None, time_scale=1.0,
                                           slip=0.0, odometry_noise=0.0, seed=0, pose_source=None, rate=None), wire)
    agent.start()
    station_args = argparse.Namespace(host="127.0.0.1", port=free_tcp_port(), voxel_size=0.02, max_voxels=5_000_000,
                                      no_gamepad=True, ns="mirrax", no_record=True)
    link, app, _ = start_station(station_args, ZenohOptions.tool(connect=[endpoint]), agent.desc)
    tool = Bus.open(ZenohOptions.tool(connect=[endpoint]), "mirrax")
    sv = app.scene_view
    sweeping = threading.Event()
    agent_running = True
    try:
        with WireTap(urlsplit(app.url).port) as tap, sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            pages = []
            for i in range(2):  # one at a time: the first to connect is "before"
                page = browser.new_context(viewport={"width": 1100, "height": 720}).new_page()
                page.goto(app.url)
                page.get_by_text("connected", exact=False).first.wait_for(timeout=60_000)
                wait_until(lambda i=i: len(sv.client_scenes()) == i + 1 and len(tap.order) == i + 1, 30,
                           f"browser {i + 1} on the station")
                pages.append(page)
            before, after = sv.client_scenes()
            whole = WholeChunkUploader(before.client.scene, app.map_worker, before.style)
            old, before.map = before.map, whole
            old.close()
            whole.mark(app.map_worker.all_chunks(), time.monotonic())
            before.style.colour_by = opts.colour  # the old uploader reads it as it sends
            after.set_colour_by(opts.colour)
            tool.wait_matched("cmd_scan")

            def sweep() -> None:  # back and forth across the cell at 60 deg/s (the pan's limit)
                lo, hi, rate = math.radians(-170), math.radians(170), math.radians(60)
                forward = True
                while not sweeping.is_set():
                    tool.publish("cmd_scan", m.scan_command(lo if forward else hi, hi if forward else lo, rate))
                    forward = not forward
                    sweeping.wait(abs(hi - lo) / rate + 0.8)

            threading.Thread(target=sweep, daemon=True).start()
            time.sleep(opts.warmup)  # a bench's fixed warm-up, not a wait for a condition
            st0, t0 = app.map_worker.stats, time.monotonic()
            sent0 = (whole.bytes_sent, after.map.bytes_sent)
            time.sleep(opts.seconds)
            st1, t1 = app.map_worker.stats, time.monotonic()
            sent1 = (whole.bytes_sent, after.map.bytes_sent)
            sweeping.set()
            dt = t1 - t0
            window = [[f for t, f in tap.browser(i) if t0 <= t < t1] for i in range(2)]

            # The robot stops (no more scans), the map stops growing, both browsers catch up; then
            # what each holds.
            agent.stop()
            agent_running = False
            voxels: list[int] = []

            def settled() -> bool:
                voxels.append(app.map_worker.stats.voxels)
                return (len(voxels) > 20 and voxels[-1] == voxels[-20] and app.map_worker.stats.queue_len == 0
                        and not whole.progress().pending and not after.map.progress().pending)

            wait_until(settled, 120, "the map and both uploads to settle")
            # What each browser holds, from its frames so far, until it is the map (frames keep coming).
            held = [decode_frames([]) for _ in range(2)]
            seen = [0, 0]
            mismatch: list[str | None] = ["not looked at", "not looked at"]

            def holds_the_map() -> bool:
                for i, style in enumerate((before.style, after.style)):
                    frames = tap.browser(i)
                    decode_frames([f for _, f in frames[seen[i]:]], held[i])
                    seen[i] = len(frames)
                    mismatch[i] = map_mismatch(held[i], app.map_worker, style)
                return mismatch[0] is None and mismatch[1] is None

            try:
                wait_until(holds_the_map, 30, "both browsers to hold the map", interval=0.5)
            except SystemExit:
                pass  # reported below
            chunks_held = len(after.map.held)
            clouds_drawn = sum(len(h.pieces) for h in after.map.held.values())
            browser.close()
        points_s = (st1.points_in - st0.points_in) / dt
        new_s = (st1.voxels - st0.voxels) / dt
        own = points_s * POINT_BYTES
        print(f"steady scanning, {dt:.1f} s window, map coloured by {opts.colour}: {points_s:,.0f} LiDAR points/s "
              f"into the map ({own / 1e6:.3f} MB/s at {POINT_BYTES} B a point), of which {new_s:,.0f}/s new voxels; "
              f"map now {st1.voxels:,} voxels in {chunks_held} chunks, scans dropped {st1.scans_dropped}")
        print(f"{'':24s}{'to the browser':>16s}{'map payload':>14s}{'total / points':>16s}{'map / points':>14s}"
              f"{'map / new voxels':>18s}")
        for i, label in enumerate(("before: whole chunks", "after: deltas")):
            total = sum(len(f) for f in window[i]) / dt
            payload = (sent1[i] - sent0[i]) / dt
            print(f"{label:24s}{total / 1e6:>11.3f} MB/s{payload / 1e6:>9.3f} MB/s{total / own:>15.2f}x"
                  f"{payload / own:>13.2f}x{payload / (new_s * POINT_BYTES):>17.2f}x")
        parts = bytes_by_layer(window[1])
        print("after, by what it carries: " + ", ".join(
            f"{k} {v / dt / 1e3:.1f} kB/s" for k, v in sorted(parts.items(), key=lambda kv: -kv[1])))
        print(f"map pieces sent (after): {after.map.pieces_sent}, whole-chunk re-sends {after.map.rebases}, "
              f"point clouds drawn at the end {clouds_drawn}")
        for i, label in enumerate(("before", "after")):
            verdict = "yes" if mismatch[i] is None else f"NO: {mismatch[i]}"
            print(f"{label}: the browser holds the map ({app.map_worker.stats.voxels:,} voxels, robot stopped): "
                  f"{verdict}")
        return 0 if mismatch[1] is None else 1
    finally:
        sweeping.set()
        tool.close()
        app.close()
        link.close()
        if agent_running:
            agent.stop()
        wire.close()


if __name__ == "__main__":
    sys.exit(main())
