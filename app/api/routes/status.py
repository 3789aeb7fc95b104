"""`/ws/status`: the operator page's status, pushed instead of polled.

The page at `/` shows the health summary and the model, recording and training lists. Here one socket gets one
`StatusMessage` (app/wire/messages.py) every `interval_s` (`?interval_s=`, default 2, 0.25-60): `health` always,
each list in the first message, after a `{"type": "refresh"}` from the client and when it changed since the
socket's last message, else null. The message is built and serialised on a worker thread (the lists read the
stores' folders), so the event loop only sends it, and one socket replaces the four routes the page would poll.
A bad `interval_s` or a bad client message gets an `ErrorMessage` and the
socket stays open; a list that cannot be built gets one in that message's place. At most `MAX_SOCKETS` are open
at once: one more is told so and closed (1013). The token rule is the reads' (app/api/token_gate.py: header,
`?token=` or the cookie).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from typing import Any

import orjson
from fastapi import APIRouter, WebSocket
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect

from app.api.routes.health import health_summary
from app.api.routes.models import model_list
from app.api.routes.recordings import recording_list
from app.api.routes.training import job_list
from app.teleop.service import TeleopService
from app.wire.messages import ErrorMessage, Refresh, validation_detail

log = logging.getLogger(__name__)
router = APIRouter(tags=["status"])

DEFAULT_INTERVAL_S = 2.0
INTERVAL_RANGE_S = (0.25, 60.0)
#: Open status sockets at most, per service: each builds its own messages (one page needs one).
MAX_SOCKETS = 16
#: The close code for a socket over `MAX_SOCKETS` ("try again later").
CLOSE_TOO_MANY = 1013
#: The largest client message read; a refresh is 19 bytes.
MAX_CLIENT_MESSAGE = 1024
LISTS = {"models": model_list, "recordings": recording_list, "training": job_list}


def parse_interval(raw: str | None) -> tuple[float, str | None]:
    """`?interval_s=` as seconds, and why it was refused (the default is used then)."""
    if raw is None:
        return DEFAULT_INTERVAL_S, None
    lo, hi = INTERVAL_RANGE_S
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not lo <= value <= hi:  # NaN fails it too
        return DEFAULT_INTERVAL_S, (f"interval_s must be a number of seconds in [{lo}, {hi}], not {raw!r}; "
                                    f"sending every {DEFAULT_INTERVAL_S} s")
    return value, None


class StatusFeed:
    """One socket's status messages: remembers the lists it sent last, to leave out those that did not change."""

    def __init__(self, service: TeleopService) -> None:
        self.service = service
        self._sent: dict[str, bytes] = {}

    def next_text(self, full: bool = False) -> str:
        """The next `StatusMessage` as JSON text; `full`: every list, changed or not."""
        msg: dict[str, Any] = {"type": "status", "t": time.time(), "health": health_summary(self.service)}
        sent: dict[str, bytes] = {}
        for name, build in LISTS.items():
            encoded = orjson.dumps(build(self.service))  # once: compared, and put in the message as it is
            changed = full or self._sent.get(name) != encoded
            msg[name] = orjson.Fragment(encoded) if changed else None
            sent[name] = encoded
        text = orjson.dumps(msg).decode()
        self._sent = sent  # only once the whole message is built: a failed one sent nothing
        return text


def _client_problem(message: dict[str, Any]) -> str | None:
    """Why a client's message is not a refresh (None: it is one)."""
    if message.get("bytes") is not None:
        return "binary messages are not accepted: send {\"type\": \"refresh\"} as text"
    text = message.get("text") or ""
    if len(text) > MAX_CLIENT_MESSAGE:
        return f"message of {len(text)} bytes exceeds the limit of {MAX_CLIENT_MESSAGE}"
    try:
        Refresh.model_validate_json(text)
    except ValidationError as exc:
        return validation_detail(exc) + " (this socket takes {\"type\": \"refresh\"})"
    return None


@router.websocket("/ws/status")
async def status_socket(websocket: WebSocket) -> None:
    service: TeleopService = websocket.app.state.service
    await websocket.accept()
    state = websocket.app.state
    open_now = getattr(state, "status_sockets", 0)
    if open_now >= MAX_SOCKETS:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):  # it may have left already
            await websocket.send_text(ErrorMessage(seq=None, detail=f"{open_now} status sockets are open, the "
                                                   "most this service serves; closing").to_json())
            await websocket.close(code=CLOSE_TOO_MANY, reason="too many status sockets")
        return
    state.status_sockets = open_now + 1
    try:
        await _serve(websocket, service)
    finally:
        state.status_sockets -= 1


async def _serve(websocket: WebSocket, service: TeleopService) -> None:
    interval, problem = parse_interval(websocket.query_params.get("interval_s"))
    feed = StatusFeed(service)
    refresh = asyncio.Event()
    refresh.set()  # the first message is whole
    send_lock = asyncio.Lock()

    async def send(text: str) -> None:
        async with send_lock:
            await websocket.send_text(text)

    if problem:
        await send(ErrorMessage(seq=None, detail=problem).to_json())

    async def push() -> None:
        while True:
            full = refresh.is_set()
            refresh.clear()
            try:
                text = await asyncio.to_thread(feed.next_text, full)
            except Exception as exc:  # noqa: BLE001 - a store that cannot be listed: say so, keep the socket
                log.exception("the status message could not be built")
                text = ErrorMessage(seq=None, detail=f"status unavailable: {type(exc).__name__}: {exc}").to_json()
            await send(text)
            try:
                await asyncio.wait_for(refresh.wait(), interval)
            except TimeoutError:
                pass

    async def listen() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            why = _client_problem(message)
            if why is None:
                refresh.set()
            else:
                await send(ErrorMessage(seq=None, detail=why).to_json())

    tasks = [asyncio.create_task(push()), asyncio.create_task(listen())]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in done:  # a send to a client that left ends `push`; nothing else should
            exc = task.exception()
            if exc is not None and not isinstance(exc, (WebSocketDisconnect, RuntimeError, OSError)):
                log.error("/ws/status ended: %s: %s", type(exc).__name__, exc)
    finally:
        for task in tasks:
            task.cancel()
