"""The operator socket's session rules: one operator drives at a time (`OperatorSlot`), another takes over only
when it asks, each connection's frames are rate limited, and every refusal is counted where health and the
console read it. app/api/ws.py only moves messages between the socket and this."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from app.teleop.live_state import LiveState
from app.teleop.operator_slot import OperatorConnection, OperatorSlot

HOW_TO_TAKE_OVER = 'send {"type": "hello", "takeover": true} to take over'


class RateLimiter:
    """Token bucket: `rate` frames per second with a burst of a tenth of a second."""

    def __init__(self, rate: float) -> None:
        self.rate, self.capacity = rate, max(10.0, rate / 10)
        self.tokens, self.t = self.capacity, time.perf_counter()

    def allow(self, now: float) -> bool:
        if now > self.t:  # a receipt stamped before the last one (another clock's rounding) refills nothing
            self.tokens = min(self.capacity, self.tokens + (now - self.t) * self.rate)
            self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


@dataclass(eq=False)
class OperatorLink:
    """One `/ws/operator` connection: who it is and its own rate limit."""

    conn: OperatorConnection
    limiter: RateLimiter


@dataclass(frozen=True)
class HelloOutcome:
    """What a `hello` did: `active` (already the operator), `took_over` (from `previous`, None if nobody drove)
    or `refused` (another operator drives and it did not ask to take over)."""

    result: Literal["active", "took_over", "refused"]
    previous: OperatorConnection | None = None


class OperatorSession:
    def __init__(self, slot: OperatorSlot, live: LiveState, counters: dict[str, int],
                 emit: Callable[..., None], max_frame_rate_hz: float) -> None:
        self.slot, self.live, self.counters, self._emit = slot, live, counters, emit
        self.max_frame_rate_hz = max_frame_rate_hz

    # -- connections ------------------------------------------------------------------------------------------
    def open(self, websocket: Any, name: str) -> tuple[OperatorLink, bool]:
        """A new connection, and whether it drives now (nobody else did)."""
        link = OperatorLink(OperatorConnection(websocket, name), RateLimiter(self.max_frame_rate_hz))
        if not self.slot.try_acquire(link.conn):
            return link, False
        self._mark_source(link.conn)
        self._emit("operator", f"operator {link.conn.name} connected", name=link.conn.name)
        return link, True

    def busy_detail(self) -> str:
        current = self.slot.current
        return f"another operator ({current.name if current else '?'}) is driving the robot; {HOW_TO_TAKE_OVER}"

    def hello(self, link: OperatorLink, takeover: bool, name: str | None) -> HelloOutcome:
        conn = link.conn
        if name:
            conn.name = name
        if self.slot.is_active(conn):
            self._mark_source(conn)
            return HelloOutcome("active")
        if not takeover:
            return HelloOutcome("refused")
        previous = self.slot.take_over(conn)
        self._mark_source(conn)
        self._emit("operator", f"operator {conn.name} took over" + (f" from {previous.name}" if previous else ""),
                   name=conn.name)
        return HelloOutcome("took_over", previous)

    def close(self, link: OperatorLink) -> None:
        if self.slot.release(link.conn):
            self.live.source.connected = False
            self._emit("operator", f"operator {link.conn.name} disconnected", name=link.conn.name)

    # -- frames -----------------------------------------------------------------------------------------------
    def admit(self, link: OperatorLink, recv_ns: int) -> str | None:
        """None when this connection may drive with a frame received at `recv_ns`; else why not (it is not the
        operator, or it floods: checked before validation, so a flood of bad frames is a flood too)."""
        if not self.slot.is_active(link.conn):
            return f"you are not the active operator; {HOW_TO_TAKE_OVER}"
        if not link.limiter.allow(recv_ns * 1e-9):
            return f"flood: more than {self.max_frame_rate_hz:.0f} frames/s; frame dropped"
        return None

    def refused(self, detail: str) -> None:
        """Count a message answered with an error."""
        self.live.source.errors += 1
        self.live.source.last_error = detail
        self.counters["errors"] += 1

    def _mark_source(self, conn: OperatorConnection) -> None:
        source = self.live.source
        source.connected, source.name, source.since = True, conn.name, time.time()
