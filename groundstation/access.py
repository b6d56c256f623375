"""Who may open the station: the operator token, its cookie, and the Origin and Host allow-lists.

Pure rules (no sockets), used by :mod:`groundstation.gateway` on every HTTP request and websocket
handshake:

- **The token** (as Jupyter's): made at start, printed once in the URL (``/?token=...``). A request
  that carries it gets an HttpOnly, SameSite=Lax cookie and is redirected to the same path without
  it (the token does not stay in the address bar). Every later request, page and websocket alike,
  must carry the cookie or the token. SameSite keeps the cookie off websockets that another site's
  page opens; the cookie's name holds the port, so two stations on one host keep theirs apart.
- **The Origin allow-list**: a browser always sends Origin on a websocket; only the station's own
  origins (``--allow-origin`` adds more, e.g. a TLS front) are served. No Origin (a script, not a
  browser) still needs the token.
- **The Host allow-list** on loopback: a page whose name was rebound to 127.0.0.1 (DNS rebinding)
  sends its own Host, and is refused.
- **Binding beyond loopback needs a token**: :func:`check_bind` refuses ``--no-token`` there.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

from pydantic import BaseModel, ConfigDict, field_validator

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
WILDCARD_HOSTS = ("", "0.0.0.0", "::", "[::]")


class AccessError(ValueError):
    """A setting that would open the station to more than it should (one line)."""


def new_token() -> str:
    return secrets.token_urlsafe(24)


def is_loopback(host: str) -> bool:
    """True for a bind address that only this machine can reach."""
    name = host.strip("[]")
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def check_bind(host: str, token: str | None) -> None:
    """Refuse to serve beyond loopback without a token (AccessError)."""
    if token is None and not is_loopback(host):
        raise AccessError(f"--host {host} is reachable from other machines: refusing to serve it without a token "
                          "(drop --no-token, or bind 127.0.0.1)")


def normalise_origin(origin: str) -> str:
    """``scheme://host[:port]`` in lower case, the default port dropped; AccessError if it is not one."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/"):
        raise AccessError(f"origin {origin!r} is not scheme://host[:port] (http or https)")
    host = parts.hostname.lower()
    host = f"[{host}]" if ":" in host else host
    default = 80 if parts.scheme == "http" else 443
    port = "" if parts.port in (None, default) else f":{parts.port}"
    return f"{parts.scheme}://{host}{port}"


class AccessPolicy(BaseModel):
    """The station's access rules once it is bound (``port`` is the port actually bound)."""

    model_config = ConfigDict(frozen=True)

    host: str
    port: int
    token: str | None
    extra_origins: tuple[str, ...] = ()

    @field_validator("extra_origins")
    @classmethod
    def _origins(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(normalise_origin(o) for o in value)

    @property
    def cookie_name(self) -> str:
        return f"mirrax_station_{self.port}"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    def _own_hosts(self) -> tuple[str, ...]:
        """host:port names this station answers to (empty: any, on a wildcard bind)."""
        if self.loopback:
            return tuple(f"{n}:{self.port}" for n in LOOPBACK_NAMES)
        if self.host in WILDCARD_HOSTS:
            return ()
        name = f"[{self.host}]" if ":" in self.host and not self.host.startswith("[") else self.host
        return (f"{name.lower()}:{self.port}",)

    def host_allowed(self, host_header: str | None) -> bool:
        """The Host header names this station (on loopback: a loopback name, against DNS rebinding)."""
        own = self._own_hosts()
        if not own:
            return bool(host_header)
        return host_header is not None and host_header.strip().lower() in own

    def origin_allowed(self, origin: str | None, host_header: str | None) -> bool:
        """A browser's Origin is one of the station's own (or an extra); no Origin: not a browser."""
        if origin is None:
            return True
        try:
            origin = normalise_origin(origin)
        except AccessError:
            return False  # "null" (a sandboxed frame, a file:// page) and anything malformed
        if origin in self.extra_origins:
            return True
        own = self._own_hosts()
        if not own:  # wildcard bind: the page's own origin, whatever name the browser used
            return host_header is not None and origin == f"http://{host_header.strip().lower()}"
        return origin in {f"http://{h}" for h in own}

    def token_ok(self, candidate: str | None) -> bool:
        if self.token is None:
            return True
        return candidate is not None and hmac.compare_digest(candidate.encode(), self.token.encode())

    def query_token(self, path: str) -> str | None:
        values = parse_qs(urlsplit(path).query).get("token")
        return values[-1] if values else None

    def cookie_token(self, cookie_header: str | None) -> str | None:
        if not cookie_header:
            return None
        jar = SimpleCookie()
        try:
            jar.load(cookie_header)
        except CookieError:
            return None
        morsel = jar.get(self.cookie_name)
        return morsel.value if morsel is not None else None

    def authorised(self, path: str, cookie_header: str | None) -> bool:
        """The request carries the token, in its cookie or in its query."""
        if self.token is None:
            return True
        return self.token_ok(self.cookie_token(cookie_header)) or self.token_ok(self.query_token(path))

    def set_cookie(self) -> str:
        """The Set-Cookie value that lets this browser in from now on."""
        return f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Lax"

    def url(self, display_host: str) -> str:
        """The URL to open, with the token."""
        base = f"http://{display_host}:{self.port}/"
        return base + (f"?token={self.token}" if self.token is not None else "")
