"""Bytes the ground station sends to one browser per second while the robot sweeps its LiDAR.

Runs the simulated agent and the station in this process (as ``mirrax demo`` does), starts a
stop-and-scan pan sweep (cmd_scan) and counts the WebSocket bytes sent to a real headless
Chromium (viser counts none itself, and its client's socket lives in a Web Worker that page
events do not see, so ServerConnection.send is wrapped), after a warm-up, in
steady scanning. Prints one line per figure.

    .venv/bin/python bench/bench_station_bytes.py [--seconds 10] [--warmup 4]
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mirrax.commands.agent import build_agent  # noqa: E402
from mirrax.commands.station import start_station  # noqa: E402
from robot_agent.wire import messages as m  # noqa: E402
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port  # noqa: E402

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=4.0)
    opts = ap.parse_args()
    from playwright.sync_api import sync_playwright

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    wire = Bus.open(ZenohOptions.agent(listen=[endpoint]), "mirrax")
    agent = build_agent(argparse.Namespace(sim=True, servos=None, world=None, description=None, time_scale=1.0,
                                           slip=0.0, odometry_noise=0.0, seed=0, pose_source=None, rate=None), wire)
    agent.start()
    web_port = free_tcp_port()
    station_args = argparse.Namespace(host="127.0.0.1", port=web_port, voxel_size=0.02, max_voxels=5_000_000,
                                      no_gamepad=True, ns="mirrax", no_record=True)
    link, app, _ = start_station(station_args, ZenohOptions.tool(connect=[endpoint]), agent.desc)
    tool = Bus.open(ZenohOptions.tool(connect=[endpoint]), "mirrax")
    lock = threading.Lock()
    received = {"bytes": 0, "frames": 0}

    # viser's browser client keeps its WebSocket in a Web Worker, out of reach of the page's
    # DevTools events, so count on the server: every message viser sends goes through
    # ServerConnection.send (one connected browser: these are its bytes).
    from websockets.asyncio.server import ServerConnection

    original_send = ServerConnection.send

    async def counting_send(self, message, *args, **kwargs):
        with lock:
            received["bytes"] += len(message)
            received["frames"] += 1
        return await original_send(self, message, *args, **kwargs)

    ServerConnection.send = counting_send

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1100, "height": 720})
            page.goto(app.url)
            page.get_by_text("connected", exact=False).first.wait_for(timeout=30_000)
            tool.wait_matched("cmd_scan")
            # Sweep back and forth across the cell for the whole run (60 deg/s: the pan's limit).
            sweeping = threading.Event()

            def sweep() -> None:
                lo, hi, rate = math.radians(-170), math.radians(170), math.radians(60)
                forward = True
                while not sweeping.is_set():
                    tool.publish("cmd_scan", m.scan_command(lo if forward else hi, hi if forward else lo, rate))
                    forward = not forward
                    sweeping.wait(abs(hi - lo) / rate + 0.8)

            threading.Thread(target=sweep, daemon=True).start()
            time.sleep(opts.warmup)
            with lock:
                b0, f0 = received["bytes"], received["frames"]
            pts0 = app.map_worker.stats.points_in
            sent0 = app.scene_view.chunks.bytes_sent
            t0 = time.monotonic()
            time.sleep(opts.seconds)
            dt = time.monotonic() - t0
            with lock:
                b1, f1 = received["bytes"], received["frames"]
            pts1 = app.map_worker.stats.points_in
            sent1 = app.scene_view.chunks.bytes_sent
            sweeping.set()
            browser.close()
        st = app.map_worker.stats
        print(f"station -> browser, steady scanning: {(b1 - b0) / dt / 1e6:.2f} MB/s in "
              f"{(f1 - f0) / dt:.1f} WebSocket frames/s")
        print(f"  of which map chunks (payload, as sent by the station): {(sent1 - sent0) / dt / 1e6:.2f} MB/s")
        print(f"  LiDAR points into the map: {(pts1 - pts0) / dt:,.0f} points/s; map now {st.voxels:,} voxels in "
              f"{len(app.scene_view.chunks.nodes)} chunks ({st.memory_bytes / 1e6:.1f} MB); "
              f"scans dropped {st.scans_dropped}")
        print(f"  for scale, re-sending the whole map every second would be {st.voxels * 9 / 1e6:.2f} MB/s "
              "(9 bytes a point: float16 xyz + rgb)")
    finally:
        tool.close()
        app.close()
        link.close()
        agent.stop()
        wire.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
