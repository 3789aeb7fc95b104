"""The Viser scene through the app's own port, at `/scene/`: its page served, its WebSocket handed over or relayed.

Viser listens on loopback only (`service.console_port`); beyond loopback, this is the one way to the scene, and
the token rule of `app/api/token_gate.py` guards it like every other route. The page (one self-contained
`index.html`, as Viser's client is built) is fetched once per port and served from memory, compressed as Viser
compressed it. The client derives its socket's URL from the page's (`/scene/` -> `ws://host/scene`), so both
`/scene` and `/scene/` accept it.

The service's event loop is the control path's, and a browser that connects is sent the whole scene (0.3-1.1 MB)
at once, then every update. So a socket that passed the token rule is handed to the scene's process whole
(`_hand_off`): its descriptor goes over a Unix socket with its upgrade request (app/api/socket_handoff.py takes it
from uvicorn, app/console/socket_splice.py splices it to Viser there), and from then on no byte of it passes
through this process; `HandOffFirst`, the app's outermost middleware, does that before the app's routing runs.
Where that cannot be (no descriptor passing, `--no-scene-handoff`, a server without the
extension, the scene's process not taking it) the socket is relayed here, message by message in both
directions, with the subprotocol the browser offered (Viser's version check) and no compression; the scene's side
of every relayed socket lives on the relay's own thread and event loop (`_RelayLoop`, one per app): connecting to
Viser, reading its bytes, parsing its frames as raw WebSocket frames (`_Upstream`) and assembling its messages all
happen there. The service's loop only sends the whole messages on to the browser, woken once per batch of them
(`_Channel`), and hands the browser's messages to the relay's loop. `GET /api/health` counts both
(`scene_sockets`).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import logging
import os
import threading
from collections.abc import Coroutine
from typing import Any

import httpx
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect

from app.api.socket_handoff import HANDOFF
from app.api.token_gate import admits
from app.core.thread_priority import followed

log = logging.getLogger("embody.scene")
router = APIRouter(include_in_schema=False)

SCENE_PATH = "/scene/"
SCENE_SOCKET_PATHS = ("/scene", "/scene/")  # the scene's WebSocket, as Viser's client derives it from the page
CLOSE_NO_SCENE = 1013  # try again later: the scene's process is not (yet) running
#: Responses kept in memory per (path, gzip): Viser's client is a single page; a few entries cover it.
CACHE_ENTRIES = 16
_PASS_HEADERS = ("content-type", "content-encoding", "cache-control", "last-modified", "etag")
#: Bytes of the scene's messages read but not yet sent to one browser before the relay stops reading for it: a
#: browser that reads slowly holds back its own scene, never the service's memory (Viser's backlog is ~1 MB).
MAX_IN_FLIGHT = 8 << 20
#: Bytes sent on to one browser before its task lets the event loop run what waits (an operator frame): a new
#: browser's scene is about 1 MB in two large messages, and sending a batch of them back to back would hold
#: the control path's loop for the whole batch (one socket write of ~1 MB per message).
SEND_QUANTUM = 64 << 10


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


class _Upstream:
    """Viser's WebSocket as raw frames over one asyncio stream of the relay's loop: its hot loop copies payloads
    and parses a 2-14 byte header, nothing more (no per-message library machinery)."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, subprotocol: str | None) -> None:
        self.reader, self.writer, self.subprotocol = reader, writer, subprotocol

    @classmethod
    async def open(cls, port: int, subprotocols: list[str], headers: dict[str, str]) -> _Upstream:
        """`headers`: what every request to the scene's port carries (`service.scene_headers`)."""
        reader, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", port, limit=1 << 22), 10)
        key = base64.b64encode(os.urandom(16)).decode()
        lines = ["GET / HTTP/1.1", f"Host: 127.0.0.1:{port}", "Upgrade: websocket", "Connection: Upgrade",
                 f"Sec-WebSocket-Key: {key}", "Sec-WebSocket-Version: 13",
                 *(f"{name}: {value}" for name, value in headers.items())]
        if subprotocols:
            lines.append(f"Sec-WebSocket-Protocol: {', '.join(subprotocols)}")
        writer.write(("\r\n".join(lines) + "\r\n\r\n").encode())
        head = (await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 10)).decode("latin-1").split("\r\n")
        if not head[0].startswith("HTTP/1.1 101"):
            writer.close()
            raise ConnectionError(f"the scene refused the socket: {head[0]}")
        accept = base64.b64encode(hashlib.sha1((key + _WS_GUID).encode()).digest()).decode()
        headers = {k.strip().lower(): v.strip() for k, _, v in (h.partition(":") for h in head[1:] if h)}
        if headers.get("sec-websocket-accept") != accept:
            writer.close()
            raise ConnectionError("the scene's handshake did not match")
        return cls(reader, writer, headers.get("sec-websocket-protocol"))

    async def recv(self) -> tuple[int, bytes] | None:
        """The next whole message (opcode 1 text / 2 binary, payload); None when the scene closed."""
        parts: list[bytes] = []
        opcode = 0
        while True:
            b0, b1 = await self.reader.readexactly(2)
            n = b1 & 0x7F
            if n == 126:
                n = int.from_bytes(await self.reader.readexactly(2), "big")
            elif n == 127:
                n = int.from_bytes(await self.reader.readexactly(8), "big")
            if b1 & 0x80:  # a server never masks; unmask anyway
                mask = await self.reader.readexactly(4)
                payload = _xor(await self.reader.readexactly(n), mask)
            else:
                payload = await self.reader.readexactly(n) if n else b""
            op = b0 & 0x0F
            if op == 8:  # close
                return None
            if op == 9:  # ping: answer, keep reading
                self.send(10, payload)
                continue
            if op == 10:
                continue
            if op:
                opcode = op
            parts.append(payload)
            if b0 & 0x80:
                return opcode, parts[0] if len(parts) == 1 else b"".join(parts)

    def send(self, opcode: int, payload: bytes) -> None:
        """One client frame (masked, as a client's must be)."""
        n = len(payload)
        if n < 126:
            header = bytes((0x80 | opcode, 0x80 | n))
        elif n < 1 << 16:
            header = bytes((0x80 | opcode, 0x80 | 126)) + n.to_bytes(2, "big")
        else:
            header = bytes((0x80 | opcode, 0x80 | 127)) + n.to_bytes(8, "big")
        mask = os.urandom(4)
        self.writer.write(header + mask + _xor(payload, mask))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.send(8, (1000).to_bytes(2, "big"))
            self.writer.close()


_WS_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


def _xor(data: bytes, mask: bytes) -> bytes:
    n = len(data)
    if not n:
        return b""
    key = (mask * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "little") ^ int.from_bytes(key, "little")).to_bytes(n, "little")


class _RelayLoop:
    """The scene sockets' own thread and event loop, beside the control path's (module docstring)."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=followed(self.loop.run_forever), name="embody-scene-relay", daemon=True)
        self.thread.start()

    @classmethod
    def of(cls, app: Any) -> _RelayLoop:
        """The app's relay, started on the first scene socket and stopped with the app."""
        relay = getattr(app.state, "scene_relay", None)
        if relay is None:
            relay = app.state.scene_relay = cls()
            app.state.shutdown_hooks.append(relay.stop)
        return relay

    def run(self, coro: Coroutine[Any, Any, Any]) -> asyncio.Future:
        """`coro` as a task of the relay's loop; the future resolves on the caller's loop."""
        return asyncio.wrap_future(asyncio.run_coroutine_threadsafe(coro, self.loop))

    def call(self, fn: Any, *args: Any) -> None:
        self.loop.call_soon_threadsafe(fn, *args)

    def stop(self) -> None:
        with contextlib.suppress(RuntimeError):  # already closed
            self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)


class _Channel:
    """One socket's messages from the relay's loop to the service's: batched (the service's loop is woken once
    for all the messages the relay read meanwhile, not once each) and bounded (the relay stops reading while more
    than MAX_IN_FLIGHT bytes wait for the browser). `None` ends the stream."""

    def __init__(self, loop: asyncio.AbstractEventLoop, relay: _RelayLoop) -> None:
        self.loop, self.relay = loop, relay
        self.lock = threading.Lock()
        self.items: list[tuple[int, bytes] | None] = []
        self.in_flight = 0
        self.woken = False
        self.ready = asyncio.Event()  # waited on and set on the service's loop only
        self.room = asyncio.Event()  # waited on and set on the relay's loop only

    async def put(self, item: tuple[int, bytes]) -> None:
        """On the relay's loop: one message, then wait while the browser is behind."""
        if self.push(item):
            await self.room.wait()

    def push(self, item: tuple[int, bytes] | None) -> bool:
        """On the relay's loop: one message (or the end), without waiting; whether the browser is behind."""
        with self.lock:
            self.items.append(item)
            self.in_flight += len(item[1]) if item else 0
            wake, self.woken = not self.woken, True
            full = self.in_flight > MAX_IN_FLIGHT
            if full:
                self.room.clear()
        if wake:
            with contextlib.suppress(RuntimeError):  # the service's loop has stopped
                self.loop.call_soon_threadsafe(self.ready.set)
        return full

    async def get(self) -> list[tuple[int, bytes] | None]:
        """On the service's loop: every message read since the last call (at least one, or [] once in a while)."""
        await self.ready.wait()
        self.ready.clear()
        with self.lock:
            items, self.items, self.woken = self.items, [], False
        return items

    def sent(self, n: int) -> None:
        """On the service's loop: `n` bytes went on to the browser."""
        with self.lock:
            was_full = self.in_flight > MAX_IN_FLIGHT
            self.in_flight -= n
            room = was_full and self.in_flight <= MAX_IN_FLIGHT
        if room:
            self.relay.call(self.room.set)


async def _pump(upstream: _Upstream, channel: _Channel) -> None:
    """On the relay's loop: the scene's messages into `channel` until either side ends."""
    try:
        while (message := await upstream.recv()) is not None:
            await channel.put(message)
    except (asyncio.IncompleteReadError, ConnectionError):
        pass
    finally:
        channel.push(None)


async def _forward(channel: _Channel, websocket: Any) -> None:
    """On the service's loop: the scene's messages on to the browser until the stream ends, one loop pass after
    every `SEND_QUANTUM` bytes so an operator frame never waits for more than about one message's write."""
    while True:
        items = await channel.get()
        sent = 0
        for item in items:
            if item is None:
                return
            opcode, payload = item
            if opcode == 2:
                await websocket.send_bytes(payload)
            else:
                await websocket.send_text(payload.decode("utf-8"))
            sent += len(payload)
            if sent >= SEND_QUANTUM:
                channel.sent(sent)
                sent = 0
                await asyncio.sleep(0)  # one loop pass: what came meanwhile (a frame) goes first
        channel.sent(sent)


def upgrade_request(scope: dict[str, Any], extra: dict[str, str]) -> bytes:
    """The browser's upgrade request as Viser is to receive it: its headers (its WebSocket key, version and
    subprotocols) and `extra` (the scene's secret, `service.scene_headers`), for the path `/` (the query, with
    any token, stays here)."""
    own = {name.lower().encode() for name in extra}
    head = [b"GET / HTTP/1.1"] + [name + b": " + value for name, value in scope.get("headers") or ()
                                  if name not in own]
    head += [f"{name}: {value}".encode("latin-1") for name, value in extra.items()]
    return b"\r\n".join(head) + b"\r\n\r\n"


def _hand_off(scope: dict[str, Any], service: Any) -> bool:
    """Give the browser's connection to the scene's process (app/console/socket_splice.py), when both this
    server (app/api/socket_handoff.py) and the scene can: Viser then answers the handshake and sends the scene
    from there, and no byte of it passes through this process. False: proxy it here instead (nothing was sent)."""
    handoff = (scope.get("extensions") or {}).get(HANDOFF)
    give = service.scene_handoff
    if handoff is None or give is None:
        return False
    try:
        fd = handoff.duplicate()
    except OSError:
        return False
    try:
        if not give(fd, upgrade_request(scope, service.scene_headers)):
            return False
    finally:
        os.close(fd)  # the scene's process holds its own now
    handoff.release()
    return True


class HandOffFirst:
    """The scene's sockets handed to the scene's process before the app's routing runs (ASGI middleware).

    The handshake of every socket arrives on the service's event loop, the control path's, and three browsers
    connecting at once would hold it for the app's whole stack three times over (the token gate, the router
    matching every route, the route's session) before each handoff. This middleware, the app's outermost, takes
    a WebSocket handshake for `/scene` or `/scene/` that the token rule admits (`token_gate.admits`, the rule's
    one definition) and hands it off (`_hand_off`) right there. Everything else, and a scene socket it cannot
    hand off (the scene not running, no descriptor passing, the scene's process not taking it, a wrong token),
    goes on through the app, whose gate refuses a wrong token and whose route relays the rest."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "websocket" and scope.get("path") in SCENE_SOCKET_PATHS:
            service = scope["app"].state.service
            if scene_port(scope["app"]) is not None and admits(scope, service.settings.api_token) \
                    and _hand_off(scope, service):
                service.scene_sockets["handed_off"] += 1
                return
        await self.app(scope, receive, send)


@router.websocket("/scene")
@router.websocket("/scene/")
async def scene_socket(websocket: WebSocket) -> None:
    port = scene_port(websocket.app)
    if port is None:
        await websocket.close(code=CLOSE_NO_SCENE, reason="the scene is not running")
        return
    service = websocket.app.state.service
    service.scene_sockets["proxied"] += 1  # (HandOffFirst hands off what it can before the route runs)
    offered = list(websocket.scope.get("subprotocols") or [])
    relay = _RelayLoop.of(websocket.app)
    try:
        upstream = await relay.run(_Upstream.open(port, offered, service.scene_headers))
    except (OSError, TimeoutError, ConnectionError, asyncio.IncompleteReadError) as exc:
        log.warning("scene proxy: the scene's socket refused: %s", exc)
        await websocket.close(code=CLOSE_NO_SCENE, reason="the scene is not reachable")
        return
    await websocket.accept(subprotocol=upstream.subprotocol)
    channel = _Channel(asyncio.get_running_loop(), relay)
    pump = asyncio.run_coroutine_threadsafe(_pump(upstream, channel), relay.loop)

    async def up() -> None:  # the browser -> the scene
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                relay.call(upstream.send, 2, message["bytes"])
            elif message.get("text") is not None:
                relay.call(upstream.send, 1, message["text"].encode("utf-8"))

    tasks = [asyncio.create_task(_forward(channel, websocket)), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, ConnectionError, RuntimeError):
                await task
        pump.cancel()
        with contextlib.suppress(RuntimeError):  # the relay's loop has stopped (the app is shutting down)
            relay.call(upstream.close)
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await websocket.close()
