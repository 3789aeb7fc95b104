"""The wire between the web process and the servo loop's process: one Unix `SOCK_SEQPACKET` socket pair.

Each message is one packet (the kernel keeps the boundaries) whose first byte says what it is: `F` an operator
frame (app/servo/messages.py `FRAME`), `T` a target's JSON text, `P` a pickled message; a message longer than
`PART` bytes goes as `+` parts before its last one. Neither end ever blocks on the other:

- `receive()` takes what has arrived and returns at once (the servo's tick drains its side every tick);
- `send()` never waits: a packet the peer's buffer cannot take now is kept, in order, and sent by the next
  `flush()` (the servo's tick calls it, the web process's event loop when the socket is writable). Past
  `MAX_BACKLOG` kept packets the peer is not reading: `send` drops what it is given, the caller counts it.
"""

from __future__ import annotations

import pickle
import socket
from collections import deque
from typing import Any

FRAME, TARGET, PICKLED, PART = b"F", b"T", b"P", b"+"
PART_BYTES = 48 << 10
BUFFER_BYTES = 1 << 20
MAX_BACKLOG = 4096
RECV_BYTES = PART_BYTES + 1


def socket_pair() -> tuple[socket.socket, socket.socket]:
    """(the web process's end, the servo's end)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, BUFFER_BYTES)
            except OSError:
                pass
    return a, b


class Channel:
    """One end of the pair, non-blocking. `closed` once the peer is gone."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.closed = False
        self.backlog: deque[bytes] = deque()
        self.dropped = 0
        self._parts: list[bytes] = []

    def fileno(self) -> int:
        return self.sock.fileno()

    # -- sending --------------------------------------------------------------------------------------------------
    def send_raw(self, kind: bytes, payload: bytes) -> bool:
        """Send (or keep for `flush`) one message; False when it was dropped (the peer reads nothing)."""
        if self.closed:
            return False
        if len(self.backlog) >= MAX_BACKLOG:
            self.dropped += 1
            return False
        if len(payload) <= PART_BYTES:
            packets = [kind + payload]
        else:
            chunks = [payload[i:i + PART_BYTES] for i in range(0, len(payload), PART_BYTES)]
            packets = [PART + c for c in chunks[:-1]] + [kind + chunks[-1]]
        self.backlog.extend(packets)
        self.flush()
        return True

    def send(self, message: Any) -> bool:
        return self.send_raw(PICKLED, pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))

    def flush(self) -> bool:
        """Send what was kept; True when nothing is left."""
        backlog = self.backlog
        while backlog:
            try:
                self.sock.send(backlog[0])
            except (BlockingIOError, InterruptedError):
                return False
            except OSError:  # the peer is gone
                self.closed = True
                backlog.clear()
                return True
            backlog.popleft()
        return True

    # -- receiving ------------------------------------------------------------------------------------------------
    def receive(self, limit: int = 1 << 30) -> list[tuple[bytes, bytes]]:
        """Every whole message that has arrived (up to `limit`), as (kind, payload), without waiting."""
        out: list[tuple[bytes, bytes]] = []
        while len(out) < limit:
            try:
                packet = self.sock.recv(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.closed = True
                break
            if not packet:  # the peer closed its end
                self.closed = True
                break
            kind, body = packet[:1], packet[1:]
            if kind == PART:
                self._parts.append(body)
                continue
            if self._parts:
                body = b"".join([*self._parts, body])
                self._parts = []
            out.append((kind, body))
        return out

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.close()
        except OSError:
            pass


def unpickle(payload: bytes) -> Any:
    """A `P` message's object (only ever from embody's own process at the other end of the pair)."""
    return pickle.loads(payload)  # noqa: S301 - our own child or parent process, never a user's bytes
