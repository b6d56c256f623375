"""What the end-to-end tests share: the `mirrax` processes they start, the robot heard on its own
Zenoh bus (not through the station), and Debian's Chromium driving the console as a pilot would.

Every wait here has a deadline and polls a condition (the machines are shared and busy).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, ZenohOptions

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# The URL line `mirrax demo`, `station` and `review` print once: the page, with the operator token.
URL_LINE = re.compile(r"MIRRAX (?P<what>demo|station|review): open "
                      r"(?P<url>http://127\.0\.0\.1:(?P<port>\d+)/\?token=(?P<token>[\w-]{20,}))")
# The pilot's input page (keys, gamepad, heartbeat), embedded in the console.
INPUT_FRAME = "iframe[title='pilot input']"


def wait_until(pred, timeout: float, what: str, interval: float = 0.05):
    """``pred()`` once it is truthy; an AssertionError naming ``what`` (and its last value) after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = pred()
        if last:
            return last
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last})")


@dataclass
class Launched:
    """A running `mirrax` command whose first output line was its URL line."""

    proc: subprocess.Popen
    url: str
    port: int
    lines: list[str]  # stdout, as it comes
    stderr: list[str]


@contextlib.contextmanager
def mirrax_serving(*args: str, timeout: float = 90.0) -> Iterator[Launched]:
    """``python -m mirrax.cli ARGS`` until the block ends (SIGTERM, then SIGKILL after 15 s);
    yields once the command has printed its URL line."""
    proc = subprocess.Popen([sys.executable, "-m", "mirrax.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: list[str] = []
    stderr: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    threading.Thread(target=lambda: stderr.extend(proc.stderr), daemon=True).start()
    try:
        wait_until(lambda: lines or proc.poll() is not None, timeout, f"the URL line of mirrax {args[0]}")
        assert proc.poll() is None, f"mirrax {args[0]} exited: {''.join(stderr)[-2000:]}"
        hit = URL_LINE.match(lines[0])
        assert hit is not None and hit["what"] == args[0], lines
        yield Launched(proc, hit["url"], int(hit["port"]), lines, stderr)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Robot:
    """What the robot reports, heard on its own Zenoh bus (not through the station)."""

    def __init__(self, endpoint: str) -> None:
        self.bus = Bus.open(ZenohOptions.tool(connect=[endpoint]), "mirrax")
        self.lock = threading.Lock()
        self.odom = None
        self.joints: dict[str, float] = {}
        self.status = None
        self.statuses: deque = deque(maxlen=2000)
        self.status_count = 0  # every status heard (the deque keeps the newest 2000)
        self.bus.subscribe("odom", lambda msg, _r: self._set("odom", msg))
        self.bus.subscribe("joint_states", lambda msg, _r: self._set("joints", m.joint_positions(msg)))
        self.bus.subscribe("status", self._on_status)

    def _set(self, name, value) -> None:
        with self.lock:
            setattr(self, name, value)

    def _on_status(self, msg, _raw) -> None:
        with self.lock:
            self.status = msg
            self.statuses.append(msg)
            self.status_count += 1

    def statuses_since(self, count: int) -> list:
        """The statuses heard after the first ``count`` (at most the newest 2000)."""
        with self.lock:
            new = self.status_count - count
            return list(self.statuses)[-new:] if new > 0 else []

    def pose(self) -> tuple[float, float, float] | None:
        with self.lock:
            return m.odometry_to_pose2d(self.odom) if self.odom is not None else None

    def speed(self) -> float:
        with self.lock:
            vx, vy, wz = m.odometry_to_twist(self.odom)
        return math.hypot(vx, vy) + abs(wz) * 0.3

    def leg(self, name: str) -> float:
        with self.lock:
            return self.joints.get(name, math.nan)

    def outcomes(self, command: str) -> list[str]:
        with self.lock:
            return [s.last_outcome for s in self.statuses if s.last_command == command]

    def wait_mode(self, mode: str, timeout: float = 15.0) -> None:
        wait_until(lambda: self.status is not None and self.status.mode == mode, timeout, f"mode {mode}")

    def close(self) -> None:
        self.bus.close()


def canvas_png(page) -> np.ndarray:
    """The 3D view as an RGB array."""
    from PIL import Image

    data = page.locator("canvas").first.screenshot()
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def set_drive(page, vx: float, enabled: bool) -> None:
    """The Drive tab's vx typed in, and its latch ticked or unticked."""
    page.bring_to_front()  # a background tab's timers are throttled, and viser sends inputs from them
    page.get_by_role("tab", name="Drive").click()
    box = page.get_by_label("vx (m/s)")
    # Typed as a person would: a programmatic fill of the same text the field held before the
    # server snapped it back to 0 is lost in React's value tracking.
    box.click()
    box.press("Control+a")
    box.press_sequentially(str(vx))
    box.press("Enter")
    checkbox = page.get_by_label("Drive enabled")
    if enabled:
        checkbox.check()
    else:
        checkbox.uncheck()


class TaggedBrowser:
    """A Chromium whose processes the test can find (its browser process carries a unique switch)."""

    def __init__(self, playwright, chromium_path: Path) -> None:
        self.tag = uuid.uuid4().hex
        self.browser = playwright.chromium.launch(executable_path=str(chromium_path),
                                                  args=[*CHROMIUM_ARGS, f"--mirrax-e2e-browser={self.tag}"])

    def pids(self) -> list[int]:
        """The browser process and all its descendants (renderers, GPU, utilities, zygotes)."""
        parent: dict[int, int] = {}
        roots = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            pid = int(entry.name)
            parent[pid] = int(stat.rsplit(")", 1)[1].split()[1])
            if self.tag.encode() in cmdline:
                roots.append(pid)
        found = set(roots)
        grew = True
        while grew:
            grew = False
            for pid, ppid in parent.items():
                if ppid in found and pid not in found:
                    found.add(pid)
                    grew = True
        return sorted(found)

    def signal_all(self, sig: int) -> list[int]:
        pids = self.pids()
        assert pids, "no Chromium process found"
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        return pids

    def close(self) -> None:
        self.signal_all(signal.SIGCONT)  # never leave a stopped browser behind
        self.browser.close()


def wait_drawn(page) -> None:
    """Until the page's main thread has drawn a frame. A page that has just connected is still taking
    in the scene it was sent (4-12 s for the second of two pages rendering in software on this
    machine), and a click in that time waits on it, past Playwright's 30 s under load."""
    page.evaluate("new Promise(done => requestAnimationFrame(() => done(true)))")


def open_console(browser, url: str, init_script: str | None = None):
    """A page on the console, once it is connected and its input page is up (as an observer)."""
    context = browser.new_context(viewport={"width": 1100, "height": 720})
    if init_script is not None:
        context.add_init_script(init_script)
    page = context.new_page()
    page.goto(url)
    page.get_by_text("connected", exact=False).first.wait_for(timeout=30_000)
    page.frame_locator(INPUT_FRAME).get_by_text("observer", exact=False).first.wait_for(timeout=90_000)
    wait_drawn(page)
    return page


def take_control(page) -> None:
    """Become the pilot, and wait until the input page says so (its heartbeat is what drives)."""
    page.bring_to_front()  # a background tab's timers are throttled
    page.get_by_role("button", name="Take control", exact=True).click(timeout=60_000)
    page.get_by_role("button", name="Release control", exact=True).wait_for(timeout=30_000)
    page.frame_locator(INPUT_FRAME).get_by_text("PILOT", exact=False).first.wait_for(timeout=30_000)
