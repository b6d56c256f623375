"""The demo's robot loop rate with a browser connected: what the operator sees in the status line.

Starts ``mirrax demo`` (the agent in its own process, the station in another), opens the station
in a real headless Chromium (software rendering, on the same machine), drives a little so the
map grows, and reads the agent's own ``loop_hz`` and ``loop_jitter_ms`` from its status for the
measuring window. Prints the median and the minimum. Plain script; ``python bench/bench_demo_loop.py
[SECONDS]``.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import threading
import time

from playwright.sync_api import sync_playwright

from robot_agent.description import load_description
from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port

SECONDS = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main() -> None:
    desc = load_description()
    web, zport = free_tcp_port(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    demo = subprocess.Popen([sys.executable, "-m", "mirrax.cli", "demo", "--port", str(web), "--zenoh-port",
                             str(zport), "--no-record", "--no-gamepad"], stdout=subprocess.PIPE, text=True)
    try:
        line = demo.stdout.readline()
        if "open http" not in line:
            raise SystemExit(f"the demo did not start: {line!r}")
        url = line.split("open ", 1)[1].strip()
        bus = Bus.open(ZenohOptions.tool(connect=[endpoint]), "mirrax")
        samples: list[tuple[float, float]] = []
        lock = threading.Lock()
        measuring = threading.Event()

        def on_status(msg, _raw) -> None:
            if measuring.is_set() and msg.loop_hz > 0:
                with lock:
                    samples.append((msg.loop_hz, msg.loop_jitter_ms))

        bus.subscribe("status", on_status)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            time.sleep(3.0)  # let the scene and the first map chunks load
            measuring.set()
            end = time.monotonic() + SECONDS
            forward = True
            while time.monotonic() < end:  # a slow drive back and forth, so scans and the map keep coming
                for _ in range(40):
                    bus.publish("cmd_vel", m.twist(0.15 if forward else -0.15, 0.0, 0.0))
                    time.sleep(0.05)
                forward = not forward
            measuring.clear()
            browser.close()
        bus.close()
    finally:
        demo.terminate()
        demo.wait(30)
    with lock:
        hz = [h for h, _ in samples]
        jitter = [j for _, j in samples]
    if not hz:
        raise SystemExit("no status with a loop rate was heard")
    print(f"demo loop with a browser connected, {SECONDS:.0f} s, {len(hz)} statuses "
          f"(target {desc.control.rate_hz:.0f} Hz):")
    print(f"  loop_hz   median {statistics.median(hz):6.1f}   min {min(hz):6.1f}")
    print(f"  jitter    median {statistics.median(jitter):6.2f} ms  max {max(jitter):6.2f} ms (p99 lateness)")


if __name__ == "__main__":
    main()
