"""A WebSocket's connection given to another process before its handshake: uvicorn's protocol, with one extension.

The scene's sockets are served by the scene's own process (app/console/socket_splice.py), while browsers open
them on the app's port, where the token rule guards them. `HandoffProtocol` is uvicorn's sans-I/O WebSocket
protocol that puts a `Handoff` in each plain (not TLS) socket's ASGI scope, under `extensions[HANDOFF]`:
`Handoff.duplicate()` gives a duplicate of the connection's descriptor (the caller owns it and passes it on),
`Handoff.release()` makes uvicorn let the connection go without writing a byte (no handshake response, no 500:
the handshake counts as done, the transport is closed). The duplicate, wherever it went, keeps the connection
open: closing one descriptor of a TCP socket sends nothing while another is open.

`embody serve` and the embedded console run uvicorn with it (`ws=HandoffProtocol`). Under any other server, or
Starlette's test client, a scope has no such extension and the route proxies the socket instead.
"""

from __future__ import annotations

import os
from typing import Any

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

HANDOFF = "embody.handoff"


class Handoff:
    """One socket's way out of uvicorn (module docstring)."""

    def __init__(self, protocol: HandoffProtocol) -> None:
        self._protocol = protocol

    def duplicate(self) -> int:
        """A new descriptor of the connection (OSError once it is gone)."""
        sock = self._protocol.transport.get_extra_info("socket")
        if sock is None:
            raise OSError("the connection has no socket")
        return os.dup(sock.fileno())

    def release(self) -> None:
        """uvicorn stops serving the connection and writes nothing more to it; its own descriptor is closed."""
        protocol = self._protocol
        protocol.handshake_complete = True  # run_asgi then sends no 500 for a handshake never answered
        protocol.close_sent = True
        protocol.transport.close()


class HandoffProtocol(WebSocketsSansIOProtocol):
    def handle_connect(self, event: Any) -> None:
        super().handle_connect(event)
        # The app's task reads the scope when it first runs, after this returns; a refused upgrade has no scope.
        scope = getattr(self, "scope", None)
        if scope is not None and not self.handshake_complete and self.scheme == "ws":
            scope["extensions"][HANDOFF] = Handoff(self)
