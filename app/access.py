"""Who may talk to the app: the websocket Origin check and the token for non-loopback binds.

Any web page open in the labeller's browser can open a websocket to ``ws://127.0.0.1:8080``;
viser would serve it the scene and take its edits. So, as Jupyter does:

- A websocket handshake whose ``Origin`` is not the app's own address is refused (HTTP 403):
  own means the same port and, on a loopback bind, a loopback host name (127.0.0.1, localhost,
  [::1] are aliases); on another bind, the host the browser used (Origin equals Host).
  Browsers always send Origin on websocket handshakes, so a handshake *without* Origin comes
  from a program (app.probe, a script), not from a web page: it is allowed on a loopback bind,
  where any local program could read the label files anyway, and needs the token otherwise.
- When the bind address is not loopback, every request needs the token printed at start. It is
  given once in the URL (``/?token=…``); the app answers with a redirect to the same page that
  sets a cookie (HttpOnly, SameSite=Strict, named after the port), which the browser then sends
  with the page and websocket requests. Programs may pass ``?token=…`` on the websocket URL.

``AccessPolicy`` is the pure decision; ``install`` hooks it into viser's websocket server
(viser 1.1.1 serves its page and websocket from one ``websockets`` server whose
``process_request`` runs for every HTTP request and handshake).
"""
from __future__ import annotations

import asyncio
import http
import ipaddress
import logging
import secrets
import socket
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

import viser

log = logging.getLogger(__name__)

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


def is_loopback(host: str) -> bool:
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


def _host_port(netloc: str, default_port: int | None) -> tuple[str, int | None] | None:
    """("host", port) of "host:port", "[v6]:port" or "host"; None when malformed."""
    try:
        parts = urlsplit("//" + netloc)
        return (parts.hostname or "").lower(), parts.port or default_port
    except ValueError:
        return None


@dataclass(frozen=True)
class Decision:
    """What to do with a request: pass it on to viser, redirect (setting the cookie), refuse."""

    action: str  # "pass", "redirect" or "refuse"
    reason: str = ""
    location: str = ""
    cookie: str = ""


PASS = Decision("pass")


@dataclass(frozen=True)
class AccessPolicy:
    bind_host: str
    port: int
    token: str | None = None  # required from every request when set

    @classmethod
    def for_bind(cls, host: str, port: int, token: str | None = None) -> "AccessPolicy":
        """Loopback binds need no token; any other bind gets one (``token`` or a new one)."""
        return cls(host, port, None if is_loopback(host) else (token or new_token()))

    @property
    def cookie_name(self) -> str:
        return f"stacklens-token-{self.port}"  # cookies ignore ports: one per app

    def origin_refusal(self, origin: str | None, host_header: str | None) -> str | None:
        """Why a websocket with this Origin is refused, or None when it is the app's own."""
        if origin is None:
            return None  # not a web page; on a non-loopback bind the token still decides
        refused = f"origin {origin!r} is not this app"
        parts = urlsplit(origin)
        if parts.scheme not in ("http", "https"):
            return refused
        own = _host_port(parts.netloc, 443 if parts.scheme == "https" else 80)
        if own is None or own[1] != self.port:
            return refused
        if own[0] in LOOPBACK_NAMES:
            return None
        if self.token is not None and own == _host_port(host_header or "", 80):
            return None  # a non-loopback bind: the address the browser used for the page
        return refused

    def has_token(self, path: str, cookie_header: str | None) -> bool:
        if self.token is None:
            return True
        given = parse_qs(urlsplit(path).query).get("token", [])
        if any(secrets.compare_digest(t, self.token) for t in given):
            return True
        try:
            cookies = SimpleCookie(cookie_header or "")
        except CookieError:
            return False
        morsel = cookies.get(self.cookie_name)
        return morsel is not None and secrets.compare_digest(morsel.value, self.token)

    def websocket(self, origin: str | None, host_header: str | None, path: str,
                  cookie_header: str | None) -> Decision:
        reason = self.origin_refusal(origin, host_header)
        if reason:
            return Decision("refuse", reason)
        if not self.has_token(path, cookie_header):
            return Decision("refuse", "this StackLens needs the token printed when it started")
        return PASS

    def page(self, path: str, cookie_header: str | None) -> Decision:
        """An HTTP request for the page or its files."""
        if self.token is None:
            return PASS
        parts = urlsplit(path)
        query = parse_qs(parts.query)
        if "token" in query:
            if not self.has_token(path, None):
                return Decision("refuse", "wrong token: open the URL StackLens printed at start")
            # the other parameters stay as they were (viser's ?websocket=… is not escaped)
            rest = "&".join(q for q in parts.query.split("&") if q.split("=")[0] != "token")
            cookie = (f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Strict")
            return Decision("redirect", location=(parts.path or "/") + (f"?{rest}" if rest else ""),
                            cookie=cookie)
        if self.has_token(path, cookie_header):
            return PASS
        return Decision("refuse", "this StackLens needs a token: open the full URL it printed "
                                  "at start (…/?token=…)")

    def url(self, host: str | None = None) -> str:
        """The address to open (with the token when one is needed)."""
        host = host or self.bind_host
        if host in ("0.0.0.0", "::", ""):
            host = socket.gethostname()
        if ":" in host:
            host = f"[{host}]"
        base = f"http://{host}:{self.port}"
        return f"{base}/?token={self.token}" if self.token else base


def install(server: viser.ViserServer, policy: AccessPolicy) -> None:
    """Put ``policy`` in front of viser's page and websocket, then drop any connection made
    before it was in place (browsers reconnect by themselves and meet the check)."""
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    ws_server = _websockets_server(server)
    serve_files = ws_server.process_request

    def process_request(connection, request):
        headers = request.headers
        if headers.get("Upgrade", "").lower() == "websocket":
            decision = policy.websocket(headers.get("Origin"), headers.get("Host"), request.path,
                                        headers.get("Cookie"))
        else:
            decision = policy.page(request.path, headers.get("Cookie"))
        if decision.action == "refuse":
            log.warning("refused %s %s: %s", headers.get("Origin") or "(no origin)",
                        request.path.partition("?")[0], decision.reason)
            return connection.respond(http.HTTPStatus.FORBIDDEN, decision.reason + "\n")
        if decision.action == "redirect":
            return Response(http.HTTPStatus.FOUND, "Found",
                            Headers([("Location", decision.location),
                                     ("Set-Cookie", decision.cookie),
                                     ("Content-Length", "0")]), b"")
        return serve_files(connection, request) if serve_files else None

    ws_server.process_request = process_request
    server._websock_server.disconnect_all_clients()


def _websockets_server(server: viser.ViserServer):
    """The ``websockets`` Server inside viser: what ``async with serve(...)`` bound in the
    coroutine that runs it on viser's event loop. Fails loudly (no unguarded app) when viser
    changes."""
    loop = server._websock_server._background_event_loop

    async def find():
        for task in asyncio.all_tasks():
            frame = getattr(task.get_coro(), "cr_frame", None)
            if frame is not None and "serve_future" in frame.f_locals:
                return frame.f_locals["serve_future"]  # the websockets Server
        return None

    found = asyncio.run_coroutine_threadsafe(find(), loop).result(timeout=10) if loop else None
    if found is None or not hasattr(found, "process_request"):
        raise RuntimeError(f"cannot guard viser {viser.__version__}'s websocket server: "
                           "StackLens refuses to serve without its origin check")
    return found
