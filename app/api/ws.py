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
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from app.api.deps import websocket_token_ok
from app.teleop.operator_slot import OperatorConnection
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
)

log = logging.getLogger("embody.ws")
router = APIRouter()


def _validation_detail(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:3]:
        where = ".".join(str(p) for p in err.get("loc", ())) or "message"
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts)


class _RateLimiter:
    """Token bucket: `rate` frames per second with a burst of a tenth of a second."""

    def __init__(self, rate: float) -> None:
        self.rate, self.capacity = rate, max(10.0, rate / 10)
        self.tokens, self.t = self.capacity, time.perf_counter()

    def allow(self, now: float) -> bool:
        self.tokens = min(self.capacity, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


async def _send(ws: WebSocket, msg: Message) -> None:
    try:
        await ws.send_text(msg.to_json())
    except Exception:  # the client went away; the receive loop will notice
        pass


@router.websocket("/ws/operator")
async def operator_socket(websocket: WebSocket) -> None:
    service: TeleopService = websocket.app.state.service
    settings = service.settings
    if not websocket_token_ok(websocket):
        await websocket.close(code=CLOSE_POLICY, reason="missing or wrong API token (?token=...)")
        return
    await websocket.accept()
    name = websocket.query_params.get("name") or f"{websocket.client.host}:{websocket.client.port}"
    conn = OperatorConnection(websocket, name)
    limiter = _RateLimiter(settings.max_frame_rate_hz)

    def activate() -> None:
        service.live.source.connected = True
        service.live.source.name = conn.name
        service.live.source.since = time.time()

    if service.operator.try_acquire(conn):
        activate()
        await _send(websocket, Welcome(model=service.active and service.active.id,
                                       angle_order="app.operator.angles.ANGLE_NAMES"))
        service.emit("operator", f"operator {conn.name} connected", name=conn.name)
    else:
        current = service.operator.current
        await _send(websocket, ErrorMessage(seq=None, detail=f"another operator ({current.name if current else '?'}) "
                                            'is driving the robot; send {"type": "hello", "takeover": true} to '
                                            "take over"))
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            recv_ns = time.perf_counter_ns()
            text = message.get("text")
            if text is None:
                await _error(service, websocket, None, "binary messages are not accepted: send JSON text frames")
                continue
            if len(text) > settings.max_message_bytes:
                await _error(service, websocket, None, f"message of {len(text)} bytes exceeds the limit of "
                             f"{settings.max_message_bytes} bytes")
                continue
            parsed = parse_frame_fast(text)  # None: not proven a valid frame; the full path decides and words it
            if parsed is None:
                await _handle_text(service, conn, websocket, text, recv_ns, limiter, activate)
            else:
                seq = parsed[0]
                if not service.operator.is_active(conn):
                    await _not_active(service, websocket, seq)
                elif not limiter.allow(recv_ns * 1e-9):
                    await _flood(service, websocket, seq)
                else:
                    problem = _drive(service, seq, parsed[1], parsed[2], recv_ns)
                    if problem:
                        await _error(service, websocket, seq, problem)
            # Let the subscribers' pumps send this target now, even when frames arrive in a burst.
            await asyncio.sleep(0)
    except WebSocketDisconnect:
        pass
    except Exception:
        log.exception("operator socket failed")
    finally:
        if service.operator.release(conn):
            service.live.source.connected = False
            service.emit("operator", f"operator {conn.name} disconnected", name=conn.name)


async def _handle_text(service: TeleopService, conn: OperatorConnection, websocket: WebSocket, text: str,
                       recv_ns: int, limiter: _RateLimiter, activate: Any) -> None:
    seq = None
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        return await _error(service, websocket, None, f"not valid JSON: {exc}")
    if not isinstance(data, dict):
        return await _error(service, websocket, None, "expected a JSON object with a \"type\" field")
    if isinstance(data.get("seq"), int) and not isinstance(data.get("seq"), bool):
        seq = data["seq"]
    kind = data.get("type")
    if kind == "frame":
        if not service.operator.is_active(conn):
            return await _not_active(service, websocket, seq)
        if not limiter.allow(recv_ns * 1e-9):  # before validation: a flood of bad frames is a flood too
            return await _flood(service, websocket, seq)
        try:
            frame = OperatorFrame.model_validate(data)
        except ValidationError as exc:
            return await _error(service, websocket, seq, _validation_detail(exc))
        problem = _drive(service, frame.seq, frame.t, frame.angles, recv_ns)
        if problem:
            await _error(service, websocket, seq, problem)
    elif kind == "hello":
        try:
            hello = Hello.model_validate(data)
        except ValidationError as exc:
            return await _error(service, websocket, seq, _validation_detail(exc))
        if hello.name:
            conn.name = hello.name
        if service.operator.is_active(conn):
            activate()
            await _send(websocket, Welcome())
        elif hello.takeover:
            previous = service.operator.take_over(conn)
            activate()
            if previous is not None:
                await _send(previous.websocket, EventMessage(kind="operator", detail=f"taken over by {conn.name}; "
                                                             "closing", taken_over_by=conn.name))
                try:
                    await previous.websocket.close(code=CLOSE_TAKEN_OVER, reason=f"taken over by {conn.name}")
                except Exception:
                    pass
            service.emit("operator", f"operator {conn.name} took over"
                         + (f" from {previous.name}" if previous else ""), name=conn.name)
            await _send(websocket, Welcome(took_over=previous.name if previous else None))
        else:
            await _error(service, websocket, seq, "another operator is driving; send takeover: true to take over")
    elif kind == "ping":
        await _send(websocket, Pong(seq=seq, t=time.time()))
    else:
        await _error(service, websocket, seq, f"unknown message type {kind!r}; expected \"frame\" or \"hello\"")


def _drive(service: TeleopService, seq: int, t: float | None, angles: list[float], recv_ns: int) -> str | None:
    """A valid frame from the active operator, within the rate limit: drive the robot with it. Plain function
    (the hot path: no coroutine of its own); returns what to answer when the robot could not be driven."""
    try:
        if service.handle_values(seq, t, angles, recv_ns) is None:
            return "no model is active: activate one (POST /api/models/{id}/activate); the robot holds"
    except Exception as exc:  # a model or driver fault: report it, hold, keep serving
        log.exception("frame %s failed", seq)
        return f"internal error on this frame, robot holds: {exc}"
    return None


async def _flood(service: TeleopService, websocket: WebSocket, seq: int | None) -> None:
    await _error(service, websocket, seq, f"flood: more than {service.settings.max_frame_rate_hz:.0f} frames/s; "
                 "frame dropped")


async def _not_active(service: TeleopService, websocket: WebSocket, seq: int | None) -> None:
    await _error(service, websocket, seq, "you are not the active operator; "
                 'send {"type": "hello", "takeover": true} to take over')


async def _error(service: TeleopService, websocket: WebSocket, seq: int | None, detail: str) -> None:
    service.live.source.errors += 1
    service.live.source.last_error = detail
    service.counters["errors"] += 1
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
