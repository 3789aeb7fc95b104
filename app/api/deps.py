"""Dependencies shared by the routes: the running service and the API-token checks.

Token rules, when the service has an API token (always, beyond loopback): mutating routes need
`Authorization: Bearer <token>` (`require_token`); every other route but `GET /api/health`, the page at `/` and
its static files needs the token too, as that header, `?token=` or the `embody_token` cookie
(`app/api/token_gate.py` checks them); `/ws/operator` and `/ws/robot` take the header or `?token=`
(`websocket_token_ok`); `/ws/status` follows the reads' rule.
"""

from __future__ import annotations

import secrets
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, WebSocket, status

from app.teleop.service import TeleopService


def get_service(request: Request) -> TeleopService:
    return request.app.state.service


def _token_ok(expected: str | None, supplied: str | None) -> bool:
    return expected is None or (supplied is not None and secrets.compare_digest(expected, supplied))


def bearer(header: str | None) -> str | None:
    if header and header.lower().startswith("bearer "):
        return header[7:].strip()
    return None


TOKEN_COOKIE = "embody_token"


def supplied_token(headers: Any, query: Any, cookies: Any) -> tuple[str | None, str]:
    """The token a read supplies and where it came from ("header", "query", "cookie" or "")."""
    token = bearer(headers.get("authorization"))
    if token:
        return token, "header"
    if query.get("token"):
        return query.get("token"), "query"
    if cookies.get(TOKEN_COOKIE):
        return cookies.get(TOKEN_COOKIE), "cookie"
    return None, ""


def token_ok(expected: str | None, supplied: str | None) -> bool:
    return _token_ok(expected, supplied)


def require_token(request: Request) -> None:
    """Mutating routes: when the service has an API token, `Authorization: Bearer <token>` must carry it."""
    expected = request.app.state.service.settings.api_token
    if not _token_ok(expected, bearer(request.headers.get("authorization"))):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing or wrong API token (Authorization: Bearer ...)",
                            headers={"WWW-Authenticate": "Bearer"})


def websocket_token_ok(websocket: WebSocket) -> bool:
    expected = websocket.app.state.service.settings.api_token
    supplied = websocket.query_params.get("token") or bearer(websocket.headers.get("authorization"))
    return _token_ok(expected, supplied)


ServiceDep = Annotated[TeleopService, Depends(get_service)]
TokenDep = Depends(require_token)
