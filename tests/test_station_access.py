"""The station's access and input parts, in process: the token and Origin rules, the gateway in
front of a real viser server, the input page's websocket and heartbeat, escaping of robot text,
server-side GUI ranges, and the pilot input's twist."""

from __future__ import annotations

import contextlib
import io
import json
import math
import urllib.error
import urllib.request

import pytest
import viser
from waiting import until
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from groundstation.access import AccessError, AccessPolicy, check_bind, is_loopback, normalise_origin
from groundstation.drive import ZERO, DriveStreamer
from groundstation.escaping import html_text, md_text
from groundstation.gateway import StationGateway, admit_only_gateway
from groundstation.gui_bounds import GuiBounds
from groundstation.input_hub import InputHub, input_frame_html
from groundstation.pilot_input import InputBeat, InputError, PadState, input_twist, parse_input
from groundstation.presets import DRIVE_LIMITS

XSS = '<img src=x onerror="window.__pwned=1">'
VISER_PROTOCOL = f"viser-v{viser.__version__}"


# -- the rules ------------------------------------------------------------------------------------


def test_origin_and_host_allow_lists_on_loopback():
    pol = AccessPolicy(host="127.0.0.1", port=8080, token="t0ken")
    for origin in ("http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080", None):
        assert pol.origin_allowed(origin, "127.0.0.1:8080"), origin
    for origin in ("http://evil.example", "http://127.0.0.1:9999", "https://127.0.0.1:8080", "null", "file://"):
        assert not pol.origin_allowed(origin, "127.0.0.1:8080"), origin
    assert pol.host_allowed("127.0.0.1:8080") and pol.host_allowed("localhost:8080")
    assert not pol.host_allowed("evil.example:8080"), "a rebound name is not this station"
    extra = AccessPolicy(host="127.0.0.1", port=8080, token="t", extra_origins=("https://Station.Site:443",))
    assert extra.origin_allowed("https://station.site", "127.0.0.1:8080")


def test_a_wildcard_bind_accepts_only_the_page_s_own_origin():
    pol = AccessPolicy(host="0.0.0.0", port=8080, token="t")
    assert pol.origin_allowed("http://10.1.2.3:8080", "10.1.2.3:8080")
    assert not pol.origin_allowed("http://evil.example", "10.1.2.3:8080")


def test_the_token_is_needed_in_the_cookie_or_the_query():
    pol = AccessPolicy(host="127.0.0.1", port=8080, token="s3cret-token")
    assert not pol.authorised("/", None)
    assert not pol.authorised("/?token=wrong", None)
    assert pol.authorised("/?token=s3cret-token", None)
    assert pol.authorised("/", "other=1; mirrax_station_8080=s3cret-token")
    assert not pol.authorised("/", "mirrax_station_8081=s3cret-token"), "another station's cookie"
    cookie = pol.set_cookie()
    assert "HttpOnly" in cookie and "SameSite=Lax" in cookie
    assert pol.url("127.0.0.1") == "http://127.0.0.1:8080/?token=s3cret-token"
    assert AccessPolicy(host="127.0.0.1", port=1, token=None).authorised("/", None)


def test_binding_beyond_loopback_needs_a_token():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    check_bind("127.0.0.1", None)
    check_bind("0.0.0.0", "t")
    with pytest.raises(AccessError, match="without a token"):
        check_bind("0.0.0.0", None)
    with pytest.raises(AccessError, match="not scheme://host"):
        normalise_origin("evil.example")


def test_the_station_command_warns_off_loopback_and_refuses_no_token(capsys):
    import argparse

    from mirrax.commands import CommandError
    from mirrax.commands.station import access_settings

    assert access_settings(argparse.Namespace(host="127.0.0.1", no_token=True, allow_origin=[]), "station") == {
        "token": None, "allow_origins": ()}
    assert capsys.readouterr().err == ""
    got = access_settings(argparse.Namespace(host="0.0.0.0", no_token=False, allow_origin=[]), "station")
    assert got["token"] == "new"
    err = capsys.readouterr().err
    assert err.startswith("mirrax station: warning: serving on 0.0.0.0, not on loopback") and err.count("\n") == 1
    with pytest.raises(CommandError, match="refusing to serve it without a token"):
        access_settings(argparse.Namespace(host="0.0.0.0", no_token=True, allow_origin=[]), "station")
    with pytest.raises(CommandError, match="--allow-origin"):
        access_settings(argparse.Namespace(host="127.0.0.1", no_token=False, allow_origin=["evil"]), "station")


def test_robot_text_is_escaped_for_html_and_markdown():
    assert "<" not in html_text(XSS) and "&lt;img" in html_text(XSS)
    md = md_text("a|b *x* [l](javascript:1) `c`\n# h " + XSS)
    assert "<" not in md and "\n" not in md
    for raw in ("|", "*", "[", "]", "(", "`", "#"):
        assert f"\\{raw}" in md, raw
    assert len(html_text("x" * 5000)) < 600


# -- server-side GUI ranges -------------------------------------------------------------------------


class FakeHandle:
    def __init__(self, value, lo, hi, step=0.01, label="vx (m/s)") -> None:
        self.value, self.min, self.max, self.step, self.label = value, lo, hi, step, label
        self.callbacks = []

    def on_update(self, cb):
        self.callbacks.append(cb)

    def send(self, **props):  # what viser does with a browser's update: apply, then call back
        for k, v in props.items():
            setattr(self, k, v)
        event = type("E", (), {"client_id": 7, "target": self})()
        for cb in self.callbacks:
            cb(event)


def test_gui_values_are_clamped_to_the_station_s_own_range():
    bounds = GuiBounds()
    vx = bounds.number(FakeHandle(0.0, -0.5, 0.5))
    vx.send(value=100.0)
    assert bounds.value(vx) == 0.5 and vx.value == 0.5, "read clamped and put back in range"
    vx.send(max=1000.0, value=100.0)  # a client rewriting the range itself
    assert bounds.value(vx) == 0.5 and vx.max == 0.5
    vx.value = -0.2
    assert bounds.value(vx) == pytest.approx(-0.2)
    vx.value = math.nan
    assert bounds.value(vx) == pytest.approx(-0.2), "not a number: the last good value"
    jog = FakeHandle("+X", 0, 0)
    bounds.choice(jog, ("+X", "−X"))
    assert bounds.chosen(jog) == "+X"
    jog.value = "<script>"
    assert bounds.chosen(jog) is None


# -- pilot input ------------------------------------------------------------------------------------


def beat(**kw) -> InputBeat:
    return InputBeat(type="beat", seq=1, visible=True, **kw)


def test_input_messages_are_validated_with_one_line_errors():
    assert parse_input('{"type":"beat","seq":3,"visible":true,"keys":["forward"]}').keys == ("forward",)
    assert parse_input('{"type":"stop","source":"keyboard"}').source == "keyboard"
    for bad, where in (('{"type":"beat","seq":1,"visible":true,"keys":["fly"]}', "keys.0"),
                       ('{"type":"beat","seq":1,"visible":true,"speed":9}', "speed"),
                       ('{"type":"beat","seq":1,"visible":true,"pad":{"vx":5,"vy":0,"yaw":0,"deadman":true}}',
                        "pad.vx"),
                       ("not json", "message")):
        with pytest.raises(InputError, match=where) as err:
            parse_input(bad)
        assert "\n" not in str(err.value)


def test_keys_and_pad_give_bounded_twists():
    v = DRIVE_LIMITS.max_linear * 0.5
    assert input_twist(beat(), scale=0.5) is None
    assert input_twist(beat(keys=("forward",)), scale=0.5) == pytest.approx((v, 0, 0))
    assert input_twist(beat(keys=("forward", "back", "left")), scale=0.5) == pytest.approx((0, v, 0))
    fine = input_twist(beat(keys=("yaw_right",), fine=True), scale=1.0)
    assert fine[2] == pytest.approx(-math.radians(DRIVE_LIMITS.max_yaw_rate_deg) * 0.25)
    pad = PadState(vx=1.0, vy=0.05, yaw=-1.0, deadman=False)
    assert input_twist(beat(pad=pad), scale=1.0) is None, "no deadman, no drive"
    held = input_twist(beat(pad=pad.model_copy(update={"deadman": True})), scale=1.0)
    assert held == pytest.approx((DRIVE_LIMITS.max_linear, 0.0, -math.radians(DRIVE_LIMITS.max_yaw_rate_deg)))
    assert input_twist(beat(pad=pad.model_copy(update={"deadman": True})), scale=1.0, gamepad=False) is None


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_the_streamer_drops_every_source_without_a_heartbeat_and_steer_releases_at_once():
    sent, denied = [], []
    clock = FakeClock()
    ok = {"beat": True}
    s = DriveStreamer(sent.append, steer_timeout_s=0.6, permit=lambda: ok["beat"], on_denied=lambda: denied.append(1),
                      clock=clock)
    s.set_latched((0.1, 0.0, 0.0))
    s.steer((0.2, 0.0, 0.0))
    assert s.tick() == (0.2, 0.0, 0.0), "the input page's keys win over the latched drive"
    s.steer(None)
    assert s.tick() == (0.1, 0.0, 0.0), "released: back to the latched drive"
    ok["beat"] = False
    assert s.tick() == ZERO and denied == [1], "no heartbeat: one zero twist, everything dropped"
    ok["beat"] = True
    assert s.tick() is None, "nothing restarts when the heartbeat comes back"
    s.steer((0.3, 0.0, 0.0))
    assert s.tick() == (0.3, 0.0, 0.0)
    clock.t = 0.7
    assert s.tick() == ZERO, "a steer that stops being renewed ends by itself"


# -- the gateway in front of viser, for real --------------------------------------------------------


@pytest.fixture(scope="module")
def station():
    """A bare viser server behind the gateway, with an input hub (no robot)."""
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    messages: list = []
    hub = InputHub(lambda cid, msg: messages.append((cid, msg)), timeout_s=0.5)
    gw = StationGateway("127.0.0.1", 0, token="tok-" + "x" * 20, viser_port=server.get_port(),
                        input_handler=hub.serve)
    admit_only_gateway(server, gw.secret)
    gw.start()
    hub.attach(gw.call_soon)
    yield server, gw, hub, messages
    gw.close()
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


def ws_url(gw, path: str = "/") -> str:
    return f"ws://127.0.0.1:{gw.port}{path}"


def good_headers(gw) -> dict:
    return {"Cookie": f"{gw.policy.cookie_name}={gw.token}"}


def refused_status(url: str, **kw) -> int:
    with pytest.raises(InvalidStatus) as err:
        connect(url, open_timeout=10, **kw)
    return err.value.response.status_code


def test_websockets_need_the_token_and_an_allowed_origin(station):
    _, gw, _, _ = station
    origin = f"http://127.0.0.1:{gw.port}"
    for path in ("/", "/mirrax/input/ws"):
        assert refused_status(ws_url(gw, path), origin="http://evil.example", additional_headers=good_headers(gw),
                              subprotocols=[VISER_PROTOCOL]) == 403, path
        assert refused_status(ws_url(gw, path), origin=origin, subprotocols=[VISER_PROTOCOL]) == 401, path
        assert refused_status(ws_url(gw, path + "?token=wrong"), origin=origin) == 401, path
    with connect(ws_url(gw), origin=origin, additional_headers=good_headers(gw), subprotocols=[VISER_PROTOCOL],
                 open_timeout=10, max_size=None) as ws:
        assert len(ws.recv(timeout=10)) > 0, "through the gateway, viser talks"


def test_viser_s_own_port_admits_only_the_gateway(station):
    server, _, _, _ = station
    with connect(f"ws://127.0.0.1:{server.get_port()}/", subprotocols=[VISER_PROTOCOL], open_timeout=10,
                 max_size=None) as ws, pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008, "closed before any message"


def test_pages_need_the_token_which_becomes_a_cookie(station):
    _, gw, _, _ = station
    base = f"http://127.0.0.1:{gw.port}"

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **k):
            return None

    opener = urllib.request.build_opener(NoRedirect)
    with pytest.raises(urllib.error.HTTPError) as err:
        opener.open(base + "/")
    assert err.value.code == 401 and b"token" in err.value.read()
    with pytest.raises(urllib.error.HTTPError) as err:
        opener.open(f"{base}/?token={gw.token}")
    assert err.value.code == 303 and err.value.headers["Location"] == "/", "the token leaves the address bar"
    cookie = err.value.headers["Set-Cookie"].split(";")[0]
    for path, kind in (("/", "text/html"), ("/mirrax/input/input.html", "text/html"),
                       ("/mirrax/input/input.js", "text/javascript")):
        with opener.open(urllib.request.Request(base + path, headers={"Cookie": cookie})) as r:
            assert r.status == 200 and r.headers["Content-Type"].startswith(kind), path
    for path in ("/mirrax/input/../access.py", "/mirrax/input/nothing.js", "/etc/passwd"):
        with pytest.raises(urllib.error.HTTPError) as err:
            opener.open(urllib.request.Request(base + path, headers={"Cookie": cookie}))
        assert err.value.code == 404, path
    with pytest.raises(urllib.error.HTTPError) as err:
        opener.open(urllib.request.Request(base + "/", headers={"Cookie": cookie, "Host": f"evil.example:{gw.port}"}))
    assert err.value.code == 421, "DNS rebinding: another host name"


def test_the_input_socket_beats_for_its_browser_only(station):
    _, gw, hub, messages = station
    secret = hub.bind(41)
    assert secret in input_frame_html(secret)
    origin = f"http://127.0.0.1:{gw.port}"
    with connect(ws_url(gw, "/mirrax/input/ws?bind=unknown"), origin=origin, additional_headers=good_headers(gw),
                 open_timeout=10) as ws, pytest.raises(ConnectionClosed):
        ws.recv(timeout=10)
    hub.set_role(41, "pilot")
    with connect(ws_url(gw, f"/mirrax/input/ws?bind={secret}"), origin=origin, additional_headers=good_headers(gw),
                 open_timeout=10) as ws:
        state = json.loads(ws.recv(timeout=10))
        assert state["type"] == "state" and state["role"] == "pilot"
        assert not hub.fresh(41)
        ws.send(json.dumps({"type": "beat", "seq": 0, "visible": True, "keys": ["forward"]}))
        assert until(lambda: hub.fresh(41), 5), "a beat makes the heartbeat fresh"
        assert until(lambda: not hub.fresh(41), 5), "and it goes stale without more"
        ws.send("garbage")
        assert json.loads(ws.recv(timeout=10))["type"] == "error"
        ws.send(json.dumps({"type": "beat", "seq": 1, "visible": False}))
        assert until(lambda: any(cid == 41 and isinstance(m, InputBeat) and not m.visible for cid, m in messages), 5)
        assert not hub.fresh(41), "a hidden tab does not count as a heartbeat"
        ws.send(json.dumps({"type": "beat", "seq": 2, "visible": True, "main_age_ms": 5000}))
        assert until(lambda: "has not run" in hub.why_stale(41), 5), "the worker beats, but the page is stuck"
        assert not hub.fresh(41)
    hub.unbind(41)
    assert all(cid == 41 for cid, _ in messages)
