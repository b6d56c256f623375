"""The station's front door: one HTTP + websocket server that checks every request, serves the
pilot's input page, and relays the browser's viser websocket to viser.

Why a gateway: viser 1.1 has no hook to refuse a websocket handshake and serves only its own
client files, so it can neither check a token or an Origin nor serve the input page from its
origin (the input page must share the viser page's origin to hear the keys pressed in the 3D
view). So viser listens on a loopback port of its own, and this server, on the station's public
host and port, does what viser cannot:

- every request: the Host allow-list (loopback: against DNS rebinding), then the token (cookie,
  or ``?token=``; a page request with the token gets the cookie and a redirect without it);
- every websocket: the Origin allow-list as well (:class:`~groundstation.access.AccessPolicy`);
- ``/`` (viser's page, from viser's package) and ``/mirrax/input/*`` (the input page);
- ``/mirrax/input/ws``: the input page's websocket, to the :class:`~groundstation.input_hub.InputHub`;
- any other websocket: relayed to viser, message for message, with a per-run secret header.

viser's own port admits only connections that carry that secret (:func:`admit_only_gateway`): a
page in the pilot's browser that finds the loopback port gets nothing from it either.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import hmac
import http
import logging
import secrets
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

import viser
import websockets
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from groundstation.access import AccessPolicy, check_bind

log = logging.getLogger("mirrax.station.gateway")

VISER_ROOT = Path(viser.__file__).resolve().parent / "client" / "build"
INPUT_ROOT = Path(__file__).resolve().parent / "input_page"
INPUT_PREFIX = "/mirrax/input/"
INPUT_WS_PATH = INPUT_PREFIX + "ws"
GATEWAY_HEADER = "X-Mirrax-Gateway"
MAX_MESSAGE_BYTES = 50 * 1024 * 1024  # as viser's own server (uploads, renders)
PORT_TRIES = 1000  # as viser: the next free port if the one asked for is taken
MIME = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8"}
REFUSED_WS = "MIRRAX station: websocket refused"

InputHandler = Callable[[ServerConnection], Awaitable[None]]


def _quiet_logger(name: str) -> logging.Logger:
    """websockets logs every refused handshake at INFO with a traceback: keep it for debugging only."""
    logger = logging.getLogger(name)
    if logger.level == logging.NOTSET:
        logger.setLevel(logging.WARNING)
    return logger


class StationGateway:
    """Serves ``host:port`` (the next free port if taken; 0: any) in a thread of its own."""

    def __init__(self, host: str, port: int, *, token: str | None, viser_port: int, input_handler: InputHandler,
                 extra_origins: tuple[str, ...] = ()) -> None:
        check_bind(host, token)
        self.host = host
        self.requested_port = port
        self.token = token
        self.extra_origins = extra_origins
        self.viser_port = viser_port
        self.secret = secrets.token_urlsafe(24)
        self._input_handler = input_handler
        self.policy: AccessPolicy | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._files: dict[tuple[Path, bool], bytes] = {}
        self.refused = 0  # handshakes and requests refused, for the log and the tests

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        """Bind and serve; OSError if no port could be bound."""
        self._thread = threading.Thread(target=self._run, name="station-gateway", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise self._error

    @property
    def port(self) -> int:
        return self.policy.port if self.policy is not None else self.requested_port

    def close(self) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            with contextlib.suppress(RuntimeError):  # the loop already ended
                loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(timeout=5)

    def call_soon(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` in the gateway's loop (for the input hub's sends)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(fn, *args)

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # noqa: BLE001 - handed to start()'s caller
            self._error = exc
        finally:
            self._ready.set()
            loop.close()

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        port = self.requested_port
        last: OSError | None = None
        for _ in range(PORT_TRIES if port else 1):
            try:
                server = await serve(self._handle, self.host, port, process_request=self._process_request,
                                     select_subprotocol=_viser_subprotocol, compression=None,
                                     max_size=MAX_MESSAGE_BYTES, logger=_quiet_logger("mirrax.station.gateway.ws"))
            except OSError as exc:
                last = exc
                port += 1
                continue
            bound = server.sockets[0].getsockname()[1] if server.sockets else port
            self.policy = AccessPolicy(host=self.host, port=bound, token=self.token, extra_origins=self.extra_origins)
            self._ready.set()
            try:
                await self._stop.wait()
            finally:
                server.close()
                await server.wait_closed()
            return
        raise last if last is not None else OSError(f"no free port from {self.requested_port}")

    # -- HTTP and the handshake -----------------------------------------------------------------

    def _refuse(self, connection: ServerConnection, status: http.HTTPStatus, text: str) -> Response:
        self.refused += 1
        log.info("refused %s: %s", connection.remote_address, text)
        response = connection.respond(status, f"MIRRAX station: {text}\n")
        response.headers["Cache-Control"] = "no-store"
        return response

    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        policy = self.policy
        assert policy is not None
        headers = request.headers
        if not policy.host_allowed(headers.get("Host")):
            return self._refuse(connection, http.HTTPStatus.MISDIRECTED_REQUEST,
                                f"this station does not answer to the host name {headers.get('Host')!r}")
        websocket = headers.get("Upgrade", "").lower() == "websocket"
        if websocket and not policy.origin_allowed(headers.get("Origin"), headers.get("Host")):
            return self._refuse(connection, http.HTTPStatus.FORBIDDEN,
                                f"websocket from origin {headers.get('Origin')!r} refused (not on the allow-list)")
        query_token = policy.query_token(request.path)
        if not policy.authorised(request.path, headers.get("Cookie")):
            what = "a wrong token" if query_token is not None else "no token"
            return self._refuse(connection, http.HTTPStatus.UNAUTHORIZED,
                                f"{what}: open the URL with ?token=... that the station printed when it started")
        if websocket:
            return None  # on to _handle
        if request.headers.get("Upgrade"):
            return self._refuse(connection, http.HTTPStatus.BAD_REQUEST, "only websocket upgrades are served")
        if query_token is not None and policy.token is not None:
            return self._login(connection, request.path, policy)
        return self._file(connection, request)

    def _login(self, connection: ServerConnection, path: str, policy: AccessPolicy) -> Response:
        """The token's one use in a page's URL: the cookie, and the same page without the token."""
        parts = urlsplit(path)
        rest = urlencode([(k, v) for k, v in parse_qsl(parts.query, keep_blank_values=True) if k != "token"])
        response = connection.respond(http.HTTPStatus.SEE_OTHER, "")
        response.headers["Location"] = parts.path + (f"?{rest}" if rest else "")
        response.headers["Set-Cookie"] = policy.set_cookie()
        response.headers["Cache-Control"] = "no-store"
        response.headers["Referrer-Policy"] = "no-referrer"
        return response

    def _file(self, connection: ServerConnection, request: Request) -> Response:
        path = urlsplit(request.path).path
        if path.startswith(INPUT_PREFIX):
            root, name = INPUT_ROOT, path[len(INPUT_PREFIX):]
        else:
            root, name = VISER_ROOT, path.lstrip("/") or "index.html"
        if not name or "/" in name or "\\" in name or name.startswith(".") or not (root / name).is_file():
            return self._refuse(connection, http.HTTPStatus.NOT_FOUND, f"no such page {path!r}")
        zipped = "gzip" in request.headers.get("Accept-Encoding", "")
        body = self._read(root / name, zipped)
        headers = Headers()
        headers["Content-Type"] = MIME.get(Path(name).suffix, "application/octet-stream")
        headers["Content-Length"] = str(len(body))
        if zipped:
            headers["Content-Encoding"] = "gzip"
        headers["Cache-Control"] = "no-store"
        headers["X-Content-Type-Options"] = "nosniff"
        headers["Referrer-Policy"] = "no-referrer"
        headers["Content-Security-Policy"] = "frame-ancestors 'self'"  # no other site frames the console
        return Response(http.HTTPStatus.OK, "OK", headers, body)

    def _read(self, path: Path, zipped: bool) -> bytes:
        key = (path, zipped)
        if key not in self._files:
            raw = path.read_bytes()
            self._files[key] = gzip.compress(raw) if zipped else raw
        return self._files[key]

    # -- websockets -----------------------------------------------------------------------------

    async def _handle(self, connection: ServerConnection) -> None:
        if urlsplit(connection.request.path).path == INPUT_WS_PATH:
            await self._input_handler(connection)
        else:
            await self._relay_to_viser(connection)

    async def _relay_to_viser(self, browser: ServerConnection) -> None:
        offered = browser.subprotocol
        try:
            upstream = await connect(f"ws://127.0.0.1:{self.viser_port}/", subprotocols=[offered] if offered else None,
                                     additional_headers={GATEWAY_HEADER: self.secret}, compression=None, proxy=None,
                                     max_size=MAX_MESSAGE_BYTES, ping_interval=None, user_agent_header=None)
        except (OSError, websockets.exceptions.WebSocketException) as exc:
            log.warning("cannot reach viser on port %d: %s", self.viser_port, exc)
            await browser.close(1011, "the station's viser server is not answering")
            return
        async with upstream:
            pumps = [asyncio.create_task(_pump(browser, upstream)), asyncio.create_task(_pump(upstream, browser))]
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
            for task in pumps:
                task.cancel()
            await asyncio.gather(*pumps, return_exceptions=True)
            code, reason = upstream.close_code, upstream.close_reason
            if code is not None and code != 1006:
                await browser.close(code, reason or "")
            else:
                await browser.close()


async def _pump(source: Any, sink: Any) -> None:
    with contextlib.suppress(websockets.exceptions.ConnectionClosed):
        async for message in source:
            await sink.send(message)


def _viser_subprotocol(connection: ServerConnection, offered: Any) -> Any:
    return next((p for p in offered if p.startswith("viser-v")), None)


def admit_only_gateway(server: viser.ViserServer, secret: str) -> None:
    """Close, before viser sends it anything, every connection to viser's own port that did not
    come through the gateway (its handshake lacks the secret header).

    viser 1.1 offers no public hook that sees a connection's handshake; its infra server registers
    the raw connection (``_live_connections``) before it runs its connect callbacks, and starts
    sending only after they return, so a callback there can refuse a connection cleanly. Checked at
    start: a viser without these fails loudly here rather than serving an ungated port."""
    infra = getattr(server, "_websock_server", None)
    live = getattr(infra, "_live_connections", None)
    if infra is None or not isinstance(live, dict) or not hasattr(infra, "on_client_connect"):
        raise RuntimeError(f"viser {viser.__version__}: cannot gate its websocket (no connection registry); "
                           "the station refuses to serve it ungated")
    expected = secret.encode()

    async def admit(conn: Any) -> None:
        raw = live.get(conn.client_id)
        given = raw.request.headers.get(GATEWAY_HEADER, "") if raw is not None and raw.request is not None else ""
        if raw is not None and not hmac.compare_digest(given.encode(), expected):
            log.warning("refused a websocket on viser's own port from %s (not through the gateway)",
                        raw.remote_address)
            await raw.close(1008, "connect through the station's address")

    infra.on_client_connect(admit)
