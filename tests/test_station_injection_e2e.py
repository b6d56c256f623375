"""End to end, the live station's doors and robot text: `mirrax station` in a subprocess,
connected to a simulated agent on a loopback port that also publishes RobotStatus messages with
markup in every robot-supplied string (mode, last_command, last_outcome, faults, servo names and
faults), as a compromised or buggy robot could; a real headless Chromium; raw websocket clients.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
import viser
from e2e import CHROMIUM, CHROMIUM_ARGS, URL_LINE, mirrax_serving
from simulated_mission import agent_on_loopback
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from robot_agent.wire.session import free_tcp_port
from robot_agent.wire.status import ServoReport, StatusReport

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parents[1]
NS = "inj"
XSS = '<img src=x onerror="window.__pwned=1">'
MARKDOWN = "| *x* [y](javascript:alert(1)) `z`"


@pytest.fixture(scope="module")
def robot_endpoint(desc):
    """A simulated agent, and beside its own statuses (5 Hz) markup-laden ones (20 Hz)."""
    with agent_on_loopback(desc, NS) as (_agent, wire, endpoint):
        stop = threading.Event()

        def inject() -> None:
            seq = 1
            while not stop.wait(0.05):
                seq += 1
                wire.publish("status", StatusReport(
                    stamp=time.time(), mode=XSS, last_command=XSS, last_outcome="refused: " + XSS, outcome_seq=seq,
                    faults=(XSS, MARKDOWN), servos=(ServoReport(name=XSS, id=1, fault=XSS),)).to_msg())

        injector = threading.Thread(target=inject, daemon=True)
        injector.start()
        try:
            yield endpoint
        finally:
            stop.set()
            injector.join(timeout=5)


@pytest.fixture(scope="module")
def station(robot_endpoint):
    with mirrax_serving("station", "--connect", robot_endpoint, "--ns", NS, "--port", str(free_tcp_port()),
                        "--no-record") as station:
        hit = URL_LINE.match(station.lines[0])
        yield station.url, station.port, hit["token"]


def test_robot_text_is_shown_as_text_and_runs_no_script(station):
    from playwright.sync_api import sync_playwright

    if not CHROMIUM.exists():
        pytest.skip("chromium is not installed")
    url = station[0]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_context(viewport={"width": 1100, "height": 720}).new_page()
            page.goto(url)
            page.get_by_text("connected", exact=False).first.wait_for(timeout=30_000)
            page.get_by_text(f"mode {XSS}", exact=False).first.wait_for(timeout=30_000)  # the status lines
            page.get_by_text(f"refused: {XSS}", exact=False).first.wait_for(timeout=10_000)  # and a notice
            page.get_by_role("tab", name="Status").click()
            page.get_by_text(f"⚠ {XSS}", exact=False).first.wait_for(timeout=10_000)  # the servo table
            page.get_by_text(MARKDOWN, exact=False).first.wait_for(timeout=10_000)  # a fault, as typed
            assert page.evaluate("() => window.__pwned") is None
            assert page.locator("img[src=x]").count() == 0
        finally:
            browser.close()


def test_websockets_without_the_token_or_from_a_foreign_origin_are_refused(station):
    url, port, token = station
    ws = f"ws://127.0.0.1:{port}/"
    own = f"http://127.0.0.1:{port}"
    cookie = {"Cookie": f"mirrax_station_{port}={token}"}
    protocol = [f"viser-v{viser.__version__}"]
    cases = [  # (what, connect keywords, HTTP status)
        ("a foreign Origin", {"origin": "http://evil.example", "additional_headers": cookie}, 403),
        ("a foreign Origin, input socket", {"origin": "http://evil.example", "additional_headers": cookie,
                                           "uri": ws + "mirrax/input/ws?bind=x"}, 403),
        ("another local port's Origin", {"origin": "http://127.0.0.1:1", "additional_headers": cookie}, 403),
        ("no token", {"origin": own}, 401),
        ("a wrong token", {"origin": own, "uri": ws + "?token=not-the-token"}, 401),
    ]
    for what, kw, status in cases:
        uri = kw.pop("uri", ws)
        with pytest.raises(InvalidStatus) as err:
            connect(uri, subprotocols=protocol, open_timeout=20, **kw)
        assert err.value.response.status_code == status, what
    with connect(ws, origin=own, additional_headers=cookie, subprotocols=protocol, open_timeout=20,
                 max_size=None) as ok:
        assert len(ok.recv(timeout=20)) > 0, "with the token and the station's own Origin, viser talks"
    with connect(f"{ws}?token={token}", subprotocols=protocol, open_timeout=20, max_size=None) as script:
        assert len(script.recv(timeout=20)) > 0, "a script (no Origin) with the token in the URL is let in"
