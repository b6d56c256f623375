"""The input pages' websockets: which browser each belongs to, their heartbeats, their messages.

Each browser's panel embeds the input page with a binding secret made for that viser client
(:meth:`InputHub.bind`); the page opens ``/mirrax/input/ws?bind=...`` through the gateway (which
has checked the token and the Origin), and from then on every message it sends is that
browser's: its heartbeat (:meth:`InputHub.fresh`) and its input, handed to ``on_message`` (in the
gateway's thread: keep it short). A bad message is answered with a one-line error and counts as
"nothing held". The hub tells each page its role (pilot or observer) so it can say so.
"""

from __future__ import annotations

import asyncio
import html
import json
import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlencode, urlsplit

import websockets
from websockets.asyncio.server import ServerConnection

from groundstation.pilot_input import (
    ACTIVE_BEAT_PERIOD_S,
    BEAT_PERIOD_S,
    HEARTBEAT_TIMEOUT_S,
    MAIN_THREAD_GRACE_S,
    InputBeat,
    InputError,
    StopPress,
    parse_input,
)

log = logging.getLogger("mirrax.station.input")

INPUT_PAGE_PATH = "/mirrax/input/input.html"  # served by the gateway (INPUT_PREFIX)

MessageListener = Callable[[int, InputBeat | StopPress], None]  # (viser client id, message)
CallSoon = Callable[..., None]


@dataclass
class _Beat:
    at: float
    visible: bool
    main_age_s: float = 0.0


class InputHub:
    def __init__(self, on_message: MessageListener, *, gamepad: bool = True,
                 timeout_s: float = HEARTBEAT_TIMEOUT_S, clock: Callable[[], float] = time.monotonic) -> None:
        self.on_message = on_message
        self.gamepad = gamepad
        self.timeout_s = timeout_s
        self._clock = clock
        self._lock = threading.Lock()
        self._client_of: dict[str, int] = {}  # binding secret -> viser client id
        self._secret_of: dict[int, str] = {}
        self._beats: dict[int, _Beat] = {}
        self._sockets: dict[int, set[ServerConnection]] = {}
        self._roles: dict[int, str] = {}
        self._call_soon: CallSoon | None = None
        self.errors = 0
        self.max_gap_s = 0.0  # the longest silence of a page between two of its messages

    def attach(self, call_soon: CallSoon) -> None:
        """How to run a coroutine-starting function in the gateway's loop (for sends from other threads)."""
        self._call_soon = call_soon

    # -- bindings (viser's threads) -------------------------------------------------------------

    def bind(self, client_id: int) -> str:
        secret = secrets.token_urlsafe(18)
        with self._lock:
            self._client_of[secret] = client_id
            self._secret_of[client_id] = secret
        return secret

    def unbind(self, client_id: int) -> None:
        with self._lock:
            secret = self._secret_of.pop(client_id, None)
            self._client_of.pop(secret, None)
            self._beats.pop(client_id, None)
            self._roles.pop(client_id, None)
            sockets = self._sockets.pop(client_id, set())
        for ws in sockets:
            self._soon(ws.close, 1000, "the browser's station page closed")

    # -- heartbeats -----------------------------------------------------------------------------

    def fresh(self, client_id: int | None) -> bool:
        """True while this browser's page beats (within the timeout), runs, and is visible."""
        if client_id is None:
            return False
        with self._lock:
            beat = self._beats.get(client_id)
        return (beat is not None and beat.visible and beat.main_age_s <= MAIN_THREAD_GRACE_S
                and self._clock() - beat.at <= self.timeout_s)

    def why_stale(self, client_id: int) -> str:
        with self._lock:
            beat = self._beats.get(client_id)
            connected = bool(self._sockets.get(client_id))
        if beat is None or not connected:
            return "no input page connected in the pilot's browser"
        if not beat.visible:
            return "the pilot's console tab is hidden"
        if beat.main_age_s > MAIN_THREAD_GRACE_S:
            return f"the pilot's console page has not run for {beat.main_age_s:.1f} s"
        return f"no heartbeat from the pilot's browser for {self._clock() - beat.at:.1f} s"

    # -- roles ----------------------------------------------------------------------------------

    def set_role(self, client_id: int, role: str) -> None:
        """Tell that browser's pages their role ("pilot" or "observer")."""
        with self._lock:
            self._roles[client_id] = role
            sockets = list(self._sockets.get(client_id, ()))
        text = self._state_text(role)
        for ws in sockets:
            self._soon(_send_quietly, ws, text)

    def _state_text(self, role: str) -> str:
        return json.dumps({"type": "state", "role": role, "gamepad": self.gamepad,
                           "beat_ms": round(BEAT_PERIOD_S * 1e3), "active_beat_ms": round(ACTIVE_BEAT_PERIOD_S * 1e3),
                           "timeout_ms": round(self.timeout_s * 1e3)})

    def _soon(self, fn: Callable[..., Any], *args: Any) -> None:
        if self._call_soon is not None:
            self._call_soon(lambda: asyncio.ensure_future(fn(*args)))

    # -- one page's websocket (the gateway's loop) ----------------------------------------------

    async def serve(self, ws: ServerConnection) -> None:
        secret = (parse_qs(urlsplit(ws.request.path).query).get("bind") or [""])[-1]
        with self._lock:
            client_id = self._client_of.get(secret)
            if client_id is not None:
                self._sockets.setdefault(client_id, set()).add(ws)
                role = self._roles.get(client_id, "observer")
        if client_id is None:
            await ws.close(1008, "unknown input binding: reload the station page")
            return
        last = self._clock()
        try:
            await ws.send(self._state_text(role))
            async for text in ws:
                now = self._clock()
                self.max_gap_s = max(self.max_gap_s, now - last)
                last = now
                self._receive(ws, client_id, text, now)
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            with self._lock:
                self._sockets.get(client_id, set()).discard(ws)
                if not self._sockets.get(client_id):
                    self._beats.pop(client_id, None)  # its last page went: no heartbeat at all
            self._deliver(client_id, None)

    def _receive(self, ws: ServerConnection, client_id: int, text: str | bytes, now: float) -> None:
        try:
            msg = parse_input(text)
        except InputError as exc:
            self.errors += 1
            if self.errors <= 20 or self.errors % 1000 == 0:
                log.warning("client %d: %s", client_id, exc)
            asyncio.ensure_future(_send_quietly(ws, json.dumps({"type": "error", "error": str(exc)})))
            self._deliver(client_id, None)  # a garbled message holds nothing
            return
        if isinstance(msg, InputBeat):
            with self._lock:
                self._beats[client_id] = _Beat(now, msg.visible, msg.main_age_ms / 1e3)
        self._deliver(client_id, msg)

    def _deliver(self, client_id: int, msg: InputBeat | StopPress | None) -> None:
        try:
            self.on_message(client_id, msg if msg is not None else _NOTHING_HELD)
        except Exception:  # noqa: BLE001 - a listener's fault must not end the page's socket
            log.exception("input listener failed")


# "Nothing held": what a garbled message or a closed page counts as (the beat's time is not renewed).
_NOTHING_HELD = InputBeat(type="beat", seq=0, visible=False)


async def _send_quietly(ws: ServerConnection, text: str) -> None:
    try:
        await ws.send(text)
    except websockets.exceptions.ConnectionClosed:
        pass


def input_frame_html(secret: str) -> str:
    """The panel's frame of the input page (same origin as the station page: it hears its keys)."""
    src = html.escape(f"{INPUT_PAGE_PATH}?{urlencode({'bind': secret})}", quote=True)
    return (f'<iframe src="{src}" title="pilot input" allow="gamepad" '
            'style="display:block;width:100%;height:64px;border:0;overflow:hidden"></iframe>')
