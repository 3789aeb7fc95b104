"""The two WebSockets: `/ws/operator` (one driving operator) and `/ws/robot` (any number of subscribers).

Bad input on `/ws/operator` is answered on the same socket with `{"type": "error", "seq", "detail"}` and the
connection stays open; the robot holds its last safe target (the watchdog takes over if frames stop).
Oversized messages (beyond `max_message_bytes`) and floods (beyond `max_frame_rate_hz`) get an error too;
messages beyond the server's WebSocket size cap are closed by the protocol (1009), never crash it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from app.api.deps import websocket_token_ok
from app.teleop.operator_session import OperatorLink, OperatorSession
from app.teleop.service import TeleopService
from app.wire.messages import (
    CLOSE_POLICY,
    CLOSE_TAKEN_OVER,
    ErrorMessage,
    EventMessage,
    Hello,
    Message,
    OperatorFrame,
    Pong,
    Welcome,
    parse_frame_fast,
    validation_detail,
)

log = logging.getLogger("embody.ws")
router = APIRouter()


async def _send(ws: WebSocket, msg: Message) -> None:
    try:
        await ws.send_text(msg.to_json())
    except Exception:  # the client went away; the receive loop will notice
        pass


@router.websocket("/ws/operator")
async def operator_socket(websocket: WebSocket) -> None:
    service: TeleopService = websocket.app.state.service
    session = service.operator_session
    settings = service.settings
    if not websocket_token_ok(websocket):
        await websocket.close(code=CLOSE_POLICY, reason="missing or wrong API token (?token=...)")
        return
    await websocket.accept()
    name = websocket.query_params.get("name") or f"{websocket.client.host}:{websocket.client.port}"
    link, driving = session.open(websocket, name)
    if driving:
        await _send(websocket, Welcome(model=service.active and service.active.id,
                                       angle_order="app.operator.angles.ANGLE_NAMES"))
    else:
        await _send(websocket, ErrorMessage(seq=None, detail=session.busy_detail()))
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            recv_ns = time.perf_counter_ns()
            text = message.get("text")
            if text is None:
                await _error(session, websocket, None, "binary messages are not accepted: send JSON text frames")
                continue
            if len(text) > settings.max_message_bytes:
                await _error(session, websocket, None, f"message of {len(text)} bytes exceeds the limit of "
                             f"{settings.max_message_bytes} bytes")
                continue
            parsed = parse_frame_fast(text)  # None: not proven a valid frame; the full path decides and words it
            if parsed is None:
                await _handle_text(service, link, websocket, text, recv_ns)
            else:
                seq = parsed[0]
                problem = session.admit(link, recv_ns) or _drive(service, seq, parsed[1], parsed[2], recv_ns)
                if problem:
                    await _error(session, websocket, seq, problem)
            # Let the subscribers' pumps send this target now, even when frames arrive in a burst.
            await asyncio.sleep(0)
    except WebSocketDisconnect:
        pass
    except Exception:
        log.exception("operator socket failed")
    finally:
        session.close(link)


async def _handle_text(service: TeleopService, link: OperatorLink, websocket: WebSocket, text: str,
                       recv_ns: int) -> None:
    session = service.operator_session
    seq = None
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        return await _error(session, websocket, None, f"not valid JSON: {exc}")
    if not isinstance(data, dict):
        return await _error(session, websocket, None, "expected a JSON object with a \"type\" field")
    if isinstance(data.get("seq"), int) and not isinstance(data.get("seq"), bool):
        seq = data["seq"]
    kind = data.get("type")
    if kind == "frame":
        problem = session.admit(link, recv_ns)
        if problem:
            return await _error(session, websocket, seq, problem)
        try:
            frame = OperatorFrame.model_validate(data)
        except ValidationError as exc:
            return await _error(session, websocket, seq, validation_detail(exc))
        problem = _drive(service, frame.seq, frame.t, frame.angles, recv_ns)
        if problem:
            await _error(session, websocket, seq, problem)
    elif kind == "hello":
        try:
            hello = Hello.model_validate(data)
        except ValidationError as exc:
            return await _error(session, websocket, seq, validation_detail(exc))
        outcome = session.hello(link, hello.takeover, hello.name)
        if outcome.result == "active":
            await _send(websocket, Welcome())
        elif outcome.result == "took_over":
            previous, me = outcome.previous, link.conn.name
            if previous is not None:
                await _send(previous.websocket, EventMessage(kind="operator", detail=f"taken over by {me}; closing",
                                                             taken_over_by=me))
                try:
                    await previous.websocket.close(code=CLOSE_TAKEN_OVER, reason=f"taken over by {me}")
                except Exception:
                    pass
            await _send(websocket, Welcome(took_over=previous.name if previous else None))
        else:
            await _error(session, websocket, seq, "another operator is driving; send takeover: true to take over")
    elif kind == "ping":
        await _send(websocket, Pong(seq=seq, t=time.time()))
    else:
        await _error(session, websocket, seq, f"unknown message type {kind!r}; expected \"frame\" or \"hello\"")


def _drive(service: TeleopService, seq: int, t: float | None, angles: list[float], recv_ns: int) -> str | None:
    """A valid frame from the active operator, within the rate limit: on to the servo loop. Plain function (no
    coroutine of its own); returns what to answer when the robot could not be driven with it."""
    try:
        return service.drive(seq, t, angles, recv_ns)
    except Exception as exc:  # a fault here: report it, the robot holds (the loop's watchdog), keep serving
        log.exception("frame %s failed", seq)
        return f"internal error on this frame, robot holds: {exc}"


async def _error(session: OperatorSession, websocket: WebSocket, seq: int | None, detail: str) -> None:
    session.refused(detail)
    await _send(websocket, ErrorMessage(seq=seq, detail=detail))


@router.websocket("/ws/robot")
async def robot_socket(websocket: WebSocket) -> None:
    service: TeleopService = websocket.app.state.service
    if not websocket_token_ok(websocket):
        await websocket.close(code=CLOSE_POLICY, reason="missing or wrong API token (?token=...)")
        return
    await websocket.accept()
    sub = service.hub.subscribe()

    async def pump() -> None:
        while True:
            for text in await sub.next_batch():
                await websocket.send_text(text)
                sub.sent += 1

    async def drain() -> None:  # notice the close; subscribers have nothing to say
        while True:
            msg = await websocket.receive()
            if msg["type"] == "websocket.disconnect":
                return

    tasks = [asyncio.create_task(pump()), asyncio.create_task(drain())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        service.hub.unsubscribe(sub)
