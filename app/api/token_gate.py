"""The token rule for reads: with an API token set, nothing but the health check and the page is open.

A pure ASGI middleware, so it runs once per HTTP request or WebSocket handshake and never per WebSocket message
(the operator's frames pass it untouched). Open without the token: `GET /api/health`, the page at `/` and its
files under `/static/` (the page asks for the token and sends it with every call). Everything else, the
`/scene/` proxy of the Viser scene and `/docs` included, needs the token as `Authorization: Bearer`, `?token=`
or the `embody_token` cookie; a valid `?token=` sets that cookie (HttpOnly, SameSite=Strict), so a browser that
opened `/scene/?token=...` once keeps the scene's WebSocket authorised without the token in its URL. Wrong or
missing: 401 (WebSocket handshakes too, where the server offers the denial response; else a close, 1008).
`/ws/operator` and `/ws/robot` check the token themselves (header or `?token=`), as before; `/ws/status` (the page's
status) is a read like any other.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import parse_qs

from app.api.deps import TOKEN_COOKIE, supplied_token, token_ok

Scope = MutableMapping[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Any]], Callable[[Any], Awaitable[None]]], Awaitable[None]]

OPEN_PATHS = frozenset({"/api/health", "/", "/favicon.ico"})
OPEN_PREFIXES = ("/static/",)
#: The two sockets keep their own check (close 1008 on a wrong token), which clients already handle.
OWN_CHECK = frozenset({"/ws/operator", "/ws/robot"})
DETAIL = "missing or wrong API token (Authorization: Bearer ..., ?token=... or the embody_token cookie)"


def is_open(path: str) -> bool:
    return path in OPEN_PATHS or path in OWN_CHECK or path.startswith(OPEN_PREFIXES)


def _cookies(headers: list[tuple[bytes, bytes]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for name, value in headers:
        if name == b"cookie":
            for part in value.decode("latin-1").split(";"):
                key, _, val = part.strip().partition("=")
                if key:
                    out.setdefault(key, val)
    return out


class _Headers:
    def __init__(self, raw: list[tuple[bytes, bytes]]) -> None:
        self._raw = raw

    def get(self, name: str) -> str | None:
        key = name.lower().encode()
        for k, v in self._raw:
            if k == key:
                return v.decode("latin-1")
        return None


class _Query:
    def __init__(self, raw: bytes) -> None:
        self._q = parse_qs(raw.decode("latin-1")) if raw else {}

    def get(self, name: str) -> str | None:
        values = self._q.get(name)
        return values[0] if values else None


def cookie_header(token: str, secure: bool = False) -> bytes:
    return (f"{TOKEN_COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict" + ("; Secure" if secure else "")).encode()


def _supplied(scope: Scope) -> tuple[str | None, str]:
    raw = scope.get("headers") or []
    return supplied_token(_Headers(raw), _Query(scope.get("query_string", b"")), _cookies(raw))


def _admission(scope: Scope, expected: str | None) -> tuple[bool, str | None, str]:
    """The token rule for one HTTP request or WebSocket handshake (`expected`: the service's token, None: nothing
    is gated): whether it may pass, the token it supplied and where from (None, "" when none was needed)."""
    if expected is None or is_open(scope.get("path", "")):
        return True, None, ""
    token, where = _supplied(scope)
    return token_ok(expected, token), token, where


def admits(scope: Scope, expected: str | None) -> bool:
    """Whether the token rule lets this HTTP request or WebSocket handshake through."""
    return _admission(scope, expected)[0]


class TokenGate:
    """`TokenGate(app, expected)`: `expected()` gives the service's API token (None: nothing is gated)."""

    def __init__(self, app: ASGIApp, expected: Callable[[], str | None]) -> None:
        self.app = app
        self.expected = expected

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        kind = scope["type"]
        expected = self.expected() if kind in ("http", "websocket") else None
        admitted, token, where = _admission(scope, expected)
        if not admitted:
            await (self._deny_http(send) if kind == "http" else self._deny_websocket(scope, receive, send))
            return
        if where != "query" or kind != "http":
            await self.app(scope, receive, send)
            return
        secure = scope.get("scheme") == "https"

        async def send_with_cookie(message: Any) -> None:  # remember the token for the page's later requests
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []),
                                                  (b"set-cookie", cookie_header(token, secure))]}
            await send(message)

        await self.app(scope, receive, send_with_cookie)

    @staticmethod
    async def _deny_http(send: Any) -> None:
        body = json.dumps({"detail": DETAIL}).encode()
        await send({"type": "http.response.start", "status": 401,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"www-authenticate", b"Bearer")]})
        await send({"type": "http.response.body", "body": body})

    @staticmethod
    async def _deny_websocket(scope: Scope, receive: Any, send: Any) -> None:
        message = await receive()  # websocket.connect
        if message.get("type") != "websocket.connect":
            return
        if "websocket.http.response" in (scope.get("extensions") or {}):
            body = json.dumps({"detail": DETAIL}).encode()
            await send({"type": "websocket.http.response.start", "status": 401,
                        "headers": [(b"content-type", b"application/json"),
                                    (b"content-length", str(len(body)).encode()), (b"www-authenticate", b"Bearer")]})
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": "missing or wrong API token"})
