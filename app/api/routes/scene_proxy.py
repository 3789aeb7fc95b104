"""The Viser scene through the app's own port, at `/scene/`: its page served, its WebSocket relayed.

Viser listens on loopback only (`service.console_port`) and answers only requests that carry the scene's secret
(`service.scene_headers`, app/console/scene_secret.py), so this route, behind the Host and Origin rules and the
token rule of app/api/, is the one way to the scene. The page (one self-contained `index.html`, as Viser's
client is built) is fetched once per port and served from memory, compressed as Viser compressed it. The
client derives its socket's URL from the page's (`/scene/` -> `ws://host/scene`), so both `/scene` and `/scene/`
accept it; each browser's socket is relayed to Viser message by message by the `websockets` library, with the
subprotocol the browser offered (Viser's version check) and no compression. A browser that reads slowly holds
back its own scene (the relay reads Viser's side only as fast as it sends on), never the process's memory.
`GET /api/health` counts the sockets (`scene_sockets`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect
from websockets.typing import Subprotocol

log = logging.getLogger("embody.scene")
router = APIRouter(include_in_schema=False)

SCENE_PATH = "/scene/"
CLOSE_NO_SCENE = 1013  # try again later: the scene's process is not (yet) running
#: Responses kept in memory per (port, path, gzip): Viser's client is a single page; a few entries cover it.
CACHE_ENTRIES = 16
_PASS_HEADERS = ("content-type", "content-encoding", "cache-control", "last-modified", "etag")
#: Messages read from Viser but not yet sent on to the browser, per socket (the library's bounded queue).
UPSTREAM_QUEUE = 16


def scene_port(app: Any) -> int | None:
    return app.state.service.console_port


@router.get("/scene")
def scene_slash(request: Request) -> RedirectResponse:
    query = request.url.query
    return RedirectResponse(SCENE_PATH + (f"?{query}" if query else ""), status_code=307)


@router.get("/scene/{path:path}")
async def scene_page(path: str, request: Request) -> Response:
    port = scene_port(request.app)
    if port is None:
        return Response('{"detail": "the scene is not running (started with --no-viser, or still starting)"}',
                        status_code=503, media_type="application/json")
    gzip = "gzip" in request.headers.get("accept-encoding", "")
    cache: dict = request.app.state.__dict__.setdefault("scene_cache", {})
    key = (port, path, gzip)
    hit = cache.get(key)
    if hit is None:
        headers = {"accept-encoding": "gzip" if gzip else "identity", **request.app.state.service.scene_headers}
        async with httpx.AsyncClient(timeout=10.0) as client, \
                client.stream("GET", f"http://127.0.0.1:{port}/{path}", headers=headers) as upstream:
            body = b"".join([chunk async for chunk in upstream.aiter_raw()])
            hit = (upstream.status_code, body, {k: v for k, v in upstream.headers.items() if k in _PASS_HEADERS})
        if hit[0] == 200 and len(cache) < CACHE_ENTRIES:
            cache[key] = hit
    status, body, headers = hit
    return Response(body, status_code=status, headers=headers)


@router.websocket("/scene")
@router.websocket("/scene/")
async def scene_socket(websocket: WebSocket) -> None:
    port = scene_port(websocket.app)
    if port is None:
        await websocket.close(code=CLOSE_NO_SCENE, reason="the scene is not running")
        return
    service = websocket.app.state.service
    offered = [Subprotocol(p) for p in websocket.scope.get("subprotocols") or ()]
    try:
        upstream = await websockets.connect(f"ws://127.0.0.1:{port}/", subprotocols=offered or None,
                                            additional_headers=service.scene_headers, compression=None,
                                            max_size=None, max_queue=UPSTREAM_QUEUE, open_timeout=10,
                                            ping_interval=None)
    except (OSError, TimeoutError, websockets.InvalidHandshake) as exc:
        log.warning("scene proxy: the scene's socket refused: %s", exc)
        await websocket.close(code=CLOSE_NO_SCENE, reason="the scene is not reachable")
        return
    await websocket.accept(subprotocol=upstream.subprotocol)
    counts = service.scene_sockets
    counts["proxied"] += 1
    counts["open"] += 1

    async def down() -> None:  # the scene -> the browser
        async for message in upstream:
            if isinstance(message, bytes):
                await websocket.send_bytes(message)
            else:
                await websocket.send_text(message)

    async def up() -> None:  # the browser -> the scene
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                await upstream.send(message["bytes"])
            elif message.get("text") is not None:
                await upstream.send(message["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        counts["open"] -= 1
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, websockets.ConnectionClosed,
                                     ConnectionError, RuntimeError):
                await task
        await upstream.close()
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await websocket.close()
