"""`HandOffFirst`: a scene socket the token rule admits is handed off before the app runs; anything else goes on
through the app (whose gate refuses a wrong token and whose route relays what cannot be handed off)."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import pytest

from app.api.routes import scene_proxy
from app.api.socket_handoff import HANDOFF

TOKEN = "t0ken"


class _Handoff:
    def __init__(self) -> None:
        self.released = False

    def duplicate(self) -> int:
        import os
        return os.open(os.devnull, os.O_RDONLY)

    def release(self) -> None:
        self.released = True


def _scope(path: str = "/scene", token: str | None = TOKEN, kind: str = "websocket") -> tuple[dict, _Handoff]:
    handoff = _Handoff()
    headers = [(b"sec-websocket-key", b"abc"), (b"upgrade", b"websocket")]
    if token is not None:
        headers.append((b"authorization", f"Bearer {token}".encode()))
    return {"type": kind, "path": path, "headers": headers, "query_string": b"",
            "extensions": {HANDOFF: handoff}}, handoff


def _run(scope: dict, *, api_token: str | None = TOKEN, console_port: int | None = 8080,
         takes: bool = True) -> tuple[bool, list[bytes], dict]:
    """(whether the app behind was called, the requests the scene was given, the service's socket counts)."""
    given: list[bytes] = []

    def give(fd: int, request: bytes) -> bool:
        given.append(request)
        return takes

    service = SimpleNamespace(console_port=console_port, settings=SimpleNamespace(api_token=api_token),
                              scene_handoff=give, scene_sockets={"handed_off": 0, "proxied": 0},
                              scene_headers={"X-Embody-Scene-Secret": "s"})
    scope["app"] = SimpleNamespace(state=SimpleNamespace(service=service))
    called = []

    async def app(scope, receive, send) -> None:
        called.append(scope["path"])

    asyncio.run(scene_proxy.HandOffFirst(app)(scope, None, None))
    return bool(called), given, service.scene_sockets


@pytest.mark.parametrize("path", ["/scene", "/scene/"])
def test_an_admitted_scene_socket_is_handed_off_and_the_app_never_runs(path):
    scope, handoff = _scope(path)
    called, given, counts = _run(scope)
    assert not called and handoff.released and counts == {"handed_off": 1, "proxied": 0}
    assert given[0].startswith(b"GET / HTTP/1.1\r\n")


def test_without_a_token_set_every_scene_socket_is_admitted():
    scope, handoff = _scope(token=None)
    called, _, counts = _run(scope, api_token=None)
    assert not called and handoff.released and counts["handed_off"] == 1


@pytest.mark.parametrize("case", ["wrong token", "no token", "no scene", "scene refuses", "another path", "http"])
def test_everything_else_goes_on_through_the_app_untouched(case):
    scope, handoff = _scope(token={"wrong token": "nope", "no token": None}.get(case, TOKEN),
                            path="/ws/robot" if case == "another path" else "/scene",
                            kind="http" if case == "http" else "websocket")
    called, given, counts = _run(scope, console_port=None if case == "no scene" else 8080,
                                 takes=case != "scene refuses")
    assert called and not handoff.released and counts["handed_off"] == 0
    assert len(given) == (1 if case == "scene refuses" else 0)  # the scene is asked only for an admitted socket
