"""The operator-socket client every motion source shares (replay, the Xsens bridge, tests, benchmarks).

    async with OperatorClient(url, token=T, name="replay walk.bvh") as client:
        await client.send_frame(seq, t, angles)      # False: refused locally or not connected; never raises
    client.stats                                      # sent, refused, server errors, reconnects, ...

- Every frame is validated with app.wire.messages.OperatorFrame before it is sent; one the contract refuses
  (non-finite, outside the plausible human range) is counted and reported, never sent.
- Server messages are read in the background: `error` messages are collected (bounded), `welcome` and `event`
  are kept, any other type is ignored, so a newer server cannot break an older source.
- The connection comes back by itself: when it drops, frames are dropped (a real-time stream must not queue
  stale poses) and a reconnect with exponential backoff runs. It does not come back after the server closed it
  because another operator took over (close code 4001): taking the robot back is the user's decision.
- A token goes in an `Authorization: Bearer` header (not the URL, which servers log).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from app.wire.messages import CLOSE_TAKEN_OVER, ErrorMessage, Hello, OperatorFrame, validation_detail

MAX_KEPT_ERRORS = 200


class OperatorConnectError(ConnectionError):
    """The operator socket could not be opened, or the server refused this client as the operator."""


@dataclass
class ClientStats:
    sent: int = 0
    refused_locally: int = 0  # frames OperatorFrame refused (not sent)
    dropped_disconnected: int = 0  # frames not sent because the socket was down
    server_errors: int = 0
    reconnects: int = 0
    taken_over: bool = False
    errors: deque[ErrorMessage] = field(default_factory=lambda: deque(maxlen=MAX_KEPT_ERRORS))
    refusals: deque[tuple[int, str]] = field(default_factory=lambda: deque(maxlen=MAX_KEPT_ERRORS))
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=50))
    welcome: dict[str, Any] | None = None


class OperatorClient:
    """A reconnecting client of the service's `/ws/operator`."""

    def __init__(self, url: str, *, token: str | None = None, name: str | None = None, takeover: bool = False,
                 reconnect: bool = True, max_backoff_s: float = 2.0, open_timeout_s: float = 5.0,
                 welcome_wait_s: float = 0.5) -> None:
        self.url = url
        self.token = token
        self.name = name
        self.takeover = takeover
        self.reconnect = reconnect
        self.max_backoff_s = max_backoff_s
        self.open_timeout_s = open_timeout_s
        self.welcome_wait_s = welcome_wait_s
        self.stats = ClientStats()
        self._ws: Any = None
        self._reader: asyncio.Task[None] | None = None
        self._reconnector: asyncio.Task[None] | None = None
        self._closing = False
        self._established = False  # reconnect only a connection that once worked
        self._first_reply: asyncio.Event | None = None

    async def __aenter__(self) -> OperatorClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def connected(self) -> bool:
        return self._ws is not None

    async def connect(self) -> None:
        """Open the socket, introduce this client, and check that the server accepts it as the operator."""
        from websockets.asyncio.client import connect
        from websockets.exceptions import InvalidStatus, InvalidURI

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        try:
            ws = await connect(self.url, additional_headers=headers, open_timeout=self.open_timeout_s,
                               proxy=None, max_size=1 << 20, compression=None)
        except InvalidStatus as exc:
            status = exc.response.status_code
            hint = " (missing or wrong --token?)" if status in (401, 403) else ""
            raise OperatorConnectError(f"{self.url}: the server refused the connection, HTTP {status}{hint}") from None
        except InvalidURI as exc:
            raise OperatorConnectError(f"{self.url}: not a WebSocket URL ({exc})") from None
        except (OSError, TimeoutError) as exc:
            raise OperatorConnectError(f"{self.url}: cannot connect ({exc or type(exc).__name__})") from None
        self._ws = ws
        self._first_reply = asyncio.Event()
        self.stats.welcome = None
        errors_before = self.stats.server_errors
        self._reader = asyncio.create_task(self._read(ws), name="operator-client-reader")
        hello = Hello(takeover=self.takeover, name=self.name)
        with contextlib.suppress(Exception):
            await ws.send(hello.model_dump_json(exclude_none=True))
        # A server that speaks the full protocol answers the hello with `welcome` (only errors when another
        # operator drives and this client does not take over); one that says nothing is accepted after a wait.
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._first_reply.wait(), self.welcome_wait_s)
        if self.stats.welcome is None and self.stats.server_errors > errors_before:
            detail = self.stats.errors[-1].detail if self.stats.errors else "refused"
            await self._drop_socket()
            raise OperatorConnectError(f"{self.url}: not accepted as the operator: {detail}"
                                       + ("" if self.takeover else " (use --takeover to take over)"))
        if ws.close_code is not None:  # accepted, then closed at once: a policy refusal (e.g. a wrong token)
            await self._drop_socket()
            reason = f": {ws.close_reason}" if ws.close_reason else ""
            raise OperatorConnectError(f"{self.url}: the server closed the connection (code {ws.close_code}"
                                       f"{reason})")
        self._established = True

    async def send_frame(self, seq: int, t: float | None, angles: Any) -> bool:
        """Validate and send one frame; False when it was refused locally or the socket is down."""
        text = self.encode_frame(seq, t, angles)
        return text is not None and await self.send_text(text)

    def encode_frame(self, seq: int, t: float | None, angles: Any) -> str | None:
        """The frame as JSON text, validated by OperatorFrame; None (counted, reason kept) when it is refused.

        Separate from sending so a scheduler can encode ahead of the frame's deadline."""
        try:
            frame = OperatorFrame(seq=seq, t=t, angles=[float(a) for a in angles])
        except (ValidationError, TypeError, ValueError) as exc:
            self.stats.refused_locally += 1
            detail = validation_detail(exc, "frame") if isinstance(exc, ValidationError) else str(exc)
            self.stats.refusals.append((seq, detail))
            return None
        return frame.model_dump_json()

    async def send_text(self, text: str) -> bool:
        """Send an already encoded frame; False (counted) when the socket is down."""
        ws = self._ws
        if ws is None:
            self.stats.dropped_disconnected += 1
            self._ensure_reconnect()
            return False
        try:
            await ws.send(text)
        except Exception:  # ConnectionClosed and friends: the reader notices and reconnects
            self.stats.dropped_disconnected += 1
            await self._drop_socket()
            self._ensure_reconnect()
            return False
        self.stats.sent += 1
        return True

    async def close(self) -> None:
        self._closing = True
        if self._reconnector is not None:
            self._reconnector.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reconnector
        # Give the server a moment to answer the last frames, so their errors make it into the summary.
        await self._drop_socket(linger_s=0.05)

    async def _drop_socket(self, linger_s: float = 0.0) -> None:
        ws, reader = self._ws, self._reader
        self._ws = self._reader = None
        if ws is not None:
            if linger_s:
                await asyncio.sleep(linger_s)
            with contextlib.suppress(Exception):
                await ws.close()
        if reader is not None and reader is not asyncio.current_task():
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await reader

    async def _read(self, ws: Any) -> None:
        try:
            async for raw in ws:
                self._on_message(raw)
        except Exception:  # noqa: BLE001 - a broken socket ends the reader; reconnect decides what next
            pass
        if self._first_reply is not None:
            self._first_reply.set()  # connect() need not wait for a welcome that cannot come
        code = getattr(ws, "close_code", None)
        if code == CLOSE_TAKEN_OVER:
            self.stats.taken_over = True
        if self._ws is ws:
            self._ws = None
            self._reader = None
            self._ensure_reconnect()

    def _on_message(self, raw: str | bytes) -> None:
        try:
            msg = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            return
        if not isinstance(msg, dict):
            return
        kind = msg.get("type")
        if kind == "error":
            self.stats.server_errors += 1
            try:
                self.stats.errors.append(ErrorMessage.model_validate(msg))
            except ValidationError:
                self.stats.errors.append(ErrorMessage(detail=str(msg.get("detail"))[:500]))
        elif kind == "welcome":
            self.stats.welcome = msg
            if self._first_reply is not None:
                self._first_reply.set()
        elif kind == "event":
            self.stats.events.append(msg)
            if msg.get("taken_over_by"):
                self.stats.taken_over = True
        # any other type is ignored on purpose: a newer server must not break an older source

    def _ensure_reconnect(self) -> None:
        if (self._closing or not self.reconnect or not self._established or self.stats.taken_over
                or (self._reconnector is not None and not self._reconnector.done())):
            return
        self._reconnector = asyncio.get_running_loop().create_task(self._reconnect_loop(),
                                                                   name="operator-client-reconnect")

    async def _reconnect_loop(self) -> None:
        delay = 0.05
        while not self._closing and self._ws is None and not self.stats.taken_over:
            await asyncio.sleep(delay)
            try:
                await self.connect()
            except OperatorConnectError:
                delay = min(self.max_backoff_s, delay * 2)
                continue
            self.stats.reconnects += 1


def summary_lines(stats: ClientStats, limit: int = 5) -> list[str]:
    """Human-readable lines about what the server and the contract said (for CLI summaries)."""
    out = [f"frames sent: {stats.sent}", f"errors from the server: {stats.server_errors}"]
    if stats.refused_locally:
        out.append(f"frames refused before sending (outside the frame contract): {stats.refused_locally}")
        out += [f"  seq {seq}: {detail}" for seq, detail in list(stats.refusals)[:limit]]
    if stats.dropped_disconnected:
        out.append(f"frames dropped while disconnected: {stats.dropped_disconnected} "
                   f"(reconnects: {stats.reconnects})")
    if stats.taken_over:
        out.append("another operator took over; stopped sending")
    for err in list(stats.errors)[:limit]:
        out.append(f"  server error (seq {err.seq}): {err.detail}")
    if stats.server_errors > limit:
        out.append(f"  ... {stats.server_errors - limit} more")
    return out


def monotonic() -> float:
    """The clock sources schedule against (time.perf_counter: monotonic, high resolution)."""
    return time.perf_counter()
