"""Only embody's own pages may use the service from a browser: the Host and Origin rules, for every request.

A browser on the operator's machine visits other sites, and every page it shows can reach 127.0.0.1: it opens
cross-origin WebSockets freely, sends "simple" cross-origin POSTs without a preflight, and a page whose domain
rebinds its DNS to 127.0.0.1 reads our answers as its own. So, for every HTTP request and WebSocket handshake,
before the token rule and the routes (a pure ASGI middleware, the app's outermost):

- **Host** must name this service: a loopback name (`localhost`, `*.localhost`) or address, the bound host, an IP
  address when bound to every interface (`0.0.0.0`, `::`) or this machine's own names then, or a name in
  `allowed_hosts`. A rebinding page's requests carry its own domain as Host: 403.
- **Origin**, when a browser sends one, must be the service's own: the origin of the Host the request names
  (the page was served from here), a loopback origin on the port the request came in on, or one in
  `allowed_origins` (a reverse proxy's public origin). A foreign origin's socket or request: 403. A client that
  sends no Origin (bridges, `websockets`, curl) is not a browser page; the token rule governs it as before.
- **Mutating requests** (POST, PUT, PATCH, DELETE) that the browser marks `Sec-Fetch-Site: cross-site` are
  refused too, with or without an Origin.

The rules follow Jupyter Server's Origin and Host checks and RFC 6455 section 10.2; `*` in either allowlist
turns that check off.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Awaitable, Callable, MutableMapping
from functools import cache
from typing import Any
from urllib.parse import urlsplit

from app.core.config import Settings, is_loopback

Scope = MutableMapping[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Any]], Callable[[Any], Awaitable[None]]], Awaitable[None]]

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})
DEFAULT_PORTS = {"http": 80, "ws": 80, "https": 443, "wss": 443}


def _host_and_port(netloc: str, default_port: int | None) -> tuple[str, int | None]:
    """`name:port`, `[v6]:port` or a bare name -> (lowercase name without brackets or trailing dot, port)."""
    netloc = netloc.strip().lower()
    if netloc.startswith("["):
        name, _, rest = netloc[1:].partition("]")
        port_text = rest[1:] if rest.startswith(":") else ""
    elif netloc.count(":") == 1:
        name, _, port_text = netloc.partition(":")
    else:  # a bare IPv6 address or a name
        name, port_text = netloc, ""
    try:
        port = int(port_text) if port_text else default_port
    except ValueError:
        port = None
    return name.rstrip("."), port


def _ip(name: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(name)
    except ValueError:
        return None


def is_loopback_name(name: str) -> bool:
    """`localhost`, a `.localhost` name (RFC 6761: always this machine) or a loopback address."""
    return is_loopback(name) or name.endswith(".localhost") or name == "ip6-loopback"


@cache
def _machine_names() -> frozenset[str]:
    """This machine's own names (for a service bound to every interface)."""
    names = set()
    for lookup in (socket.gethostname, socket.getfqdn):
        try:
            names.add(lookup().lower().rstrip("."))
        except OSError:
            pass
    return frozenset(n for n in names if n)


def _split(values: str) -> frozenset[str]:
    return frozenset(v.strip().lower().rstrip("/") for v in values.split(",") if v.strip())


class OriginRules:
    """The Host and Origin rules of one service (its settings), as plain functions of headers."""

    def __init__(self, settings: Settings) -> None:
        self.bound = settings.host.strip("[]").lower()
        self.wildcard = self.bound in WILDCARD_HOSTS
        self.allowed_hosts = _split(settings.allowed_hosts)
        self.allowed_origins = _split(settings.allowed_origins)

    def host_ok(self, host_header: str | None) -> bool:
        """Whether a request's Host names this service (no Host: not a browser's request)."""
        if host_header is None or "*" in self.allowed_hosts:
            return True
        name, _ = _host_and_port(host_header, None)
        if is_loopback_name(name) or name == self.bound or name in self.allowed_hosts:
            return True
        if self.wildcard:
            return _ip(name) is not None or name in _machine_names()
        return False

    def origin_ok(self, origin: str, host_header: str | None, server_port: int | None) -> bool:
        """Whether a browser page of `origin` is the service's own (`host_header`: the request's Host, already
        accepted; `server_port`: the port the request came in on)."""
        origin = origin.strip().lower().rstrip("/")
        if "*" in self.allowed_origins or origin in self.allowed_origins:
            return True
        parts = urlsplit(origin)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            return False  # "null" (a sandboxed frame, a file), or not an origin at all
        default = DEFAULT_PORTS[parts.scheme]
        name, port = _host_and_port(parts.netloc, default)
        if host_header is not None and (name, port) == _host_and_port(host_header, default):
            return True  # the page was served by the very host and port this request names
        return is_loopback_name(name) and server_port is not None and port == server_port


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers") or ():
        if key == name:
            return value.decode("latin-1")
    return None


def refusal(scope: Scope, rules: OriginRules) -> str | None:
    """Why this request or handshake is refused (None: it passes on to the token rule and the app)."""
    host = _header(scope, b"host")
    if not rules.host_ok(host):
        return (f"Host {host!r} does not name this service: use a loopback name or the bound host, or add it to "
                "--allowed-hosts (EMBODY_ALLOWED_HOSTS)")
    origin = _header(scope, b"origin")
    server = scope.get("server")
    if origin is not None and not rules.origin_ok(origin, host, server[1] if server else None):
        return (f"Origin {origin!r} is not this service's own: a page of another site may not use it "
                "(--allowed-origins, EMBODY_ALLOWED_ORIGINS, adds a reverse proxy's)")
    if scope["type"] == "http" and scope.get("method", "GET") in MUTATING \
            and (_header(scope, b"sec-fetch-site") or "").lower() == "cross-site":
        return "a cross-site request may not change anything here (Sec-Fetch-Site: cross-site)"
    return None


class OriginGuard:
    """`OriginGuard(app, rules)`: 403 for a request or handshake that `refusal` names a reason for."""

    def __init__(self, app: ASGIApp, rules: OriginRules) -> None:
        self.app = app
        self.rules = rules

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] in ("http", "websocket"):
            reason = refusal(scope, self.rules)
            if reason is not None:
                await (_deny_http(send, reason) if scope["type"] == "http"
                       else _deny_websocket(scope, receive, send, reason))
                return
        await self.app(scope, receive, send)


def _body(reason: str) -> tuple[bytes, list[tuple[bytes, bytes]]]:
    body = json.dumps({"detail": reason}).encode()
    return body, [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]


async def _deny_http(send: Any, reason: str) -> None:
    body, headers = _body(reason)
    await send({"type": "http.response.start", "status": 403, "headers": headers})
    await send({"type": "http.response.body", "body": body})


async def _deny_websocket(scope: Scope, receive: Any, send: Any, reason: str) -> None:
    message = await receive()  # websocket.connect
    if message.get("type") != "websocket.connect":
        return
    if "websocket.http.response" in (scope.get("extensions") or {}):
        body, headers = _body(reason)
        await send({"type": "websocket.http.response.start", "status": 403, "headers": headers})
        await send({"type": "websocket.http.response.body", "body": body})
    else:
        await send({"type": "websocket.close", "code": 1008, "reason": reason[:120]})
