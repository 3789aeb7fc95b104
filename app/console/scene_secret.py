"""Viser's own port answers only the service: every request to it must carry the scene's secret.

Viser listens on 127.0.0.1, and any page in the operator's browser can reach loopback. Its socket carries the
console's GUI panel (reset, model activation, recording, retraining), so a page of another site that opened it
could drive the console. Browsers cannot put a header of their own on a WebSocket handshake or on a page's
navigation, so the scene's process makes Viser refuse (403) every request, HTTP or WebSocket, that lacks
`SECRET_HEADER` with the secret the service gave it at start (`SECRET_ENV`, read once and removed from the
environment). The service's `/scene/` route, behind the Host, Origin and token rules of `app/api/`, adds it.

Viser builds its server inside its own thread with `websockets.asyncio.server.serve`, with no option for a check
of ours, so `require_secret` wraps that function for this process (the scene's process runs nothing else), chaining
Viser's own `process_request` (its page) after the check.
"""

from __future__ import annotations

import hmac
import os
import secrets
from http import HTTPStatus
from typing import Any

SECRET_HEADER = "X-Embody-Scene-Secret"
SECRET_ENV = "EMBODY_SCENE_SECRET"


def new_secret() -> str:
    return secrets.token_urlsafe(32)


def take_secret() -> str | None:
    """The secret the service passed this process (and no child of it inherits it)."""
    return os.environ.pop(SECRET_ENV, None)


def matches(secret: str, supplied: str | None) -> bool:
    return supplied is not None and hmac.compare_digest(secret.encode(), supplied.encode())


def require_secret(secret: str) -> None:
    """From now on, every `websockets` server this process starts (Viser's) refuses a request without `secret`."""
    import websockets.asyncio.server as server

    serve = getattr(server.serve, "__wrapped_serve__", server.serve)

    def guarded_serve(handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        def check(connection: Any, request: Any) -> Any:
            if not matches(secret, request.headers.get(SECRET_HEADER)):
                return connection.respond(HTTPStatus.FORBIDDEN, "the scene answers only the embody service\n")
            return process_request(connection, request) if process_request is not None else None

        return serve(handler, *args, process_request=check, **kwargs)

    guarded_serve.__wrapped_serve__ = serve  # type: ignore[attr-defined]
    server.serve = guarded_serve  # type: ignore[assignment]
