"""Browsers' scene sockets, handed over by the service and spliced byte for byte to Viser, in the scene's process.

A browser opens the scene's WebSocket on the app's port (`/scene`); once the service has checked it (the token
rule), it gives the connection itself to this process: the socket's file descriptor, passed over a Unix datagram
socket (`SCM_RIGHTS`) with the browser's upgrade request (`app/api/routes/scene_proxy.py`, `ConsoleHost.hand_off`).
Here the request is replayed to Viser on loopback and from then on bytes go both ways unread: Viser answers the
browser's handshake itself, and every message of the scene (0.3-1.1 MB for a browser that connects, then its
updates) goes from this process to the browser without passing through the service's process, where the control
path runs. One thread, one event loop, two pumps per browser.

A datagram is `request` (the HTTP upgrade request, bytes) with exactly one descriptor; anything else is logged and
dropped (its descriptors closed).
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import socket
import threading
from collections.abc import Callable

from app.core.errors import EmbodyError

log = logging.getLogger("embody.console")

#: Bytes one pump reads at a time.
CHUNK = 256 << 10
#: The largest upgrade request taken (a browser's is well under 4 KB).
MAX_REQUEST = 64 << 10


class HandoffError(EmbodyError):
    """A handed-over socket that cannot be spliced (no descriptor, a request that is not a WebSocket upgrade)."""


def check_request(request: bytes) -> None:
    """Refuse what is not one HTTP/1.1 WebSocket upgrade request (its head only, ending in a blank line)."""
    if not request.startswith(b"GET ") or not request.endswith(b"\r\n\r\n") or b"\r\n\r\n" in request[:-4]:
        raise HandoffError("not one HTTP request head")
    if b"\r\nupgrade: websocket\r\n" not in request.lower():
        raise HandoffError("not a WebSocket upgrade")


def is_loopback_peer(sock: socket.socket) -> bool:
    """Whether `sock`'s peer is on this machine (a loopback address; False when it has none to tell)."""
    try:
        peer = sock.getpeername()
    except OSError:
        return False
    if not isinstance(peer, tuple) or not peer:
        return sock.family == socket.AF_UNIX
    try:
        address = ipaddress.ip_address(peer[0])
    except ValueError:
        return False
    mapped = getattr(address, "ipv4_mapped", None)  # ::ffff:127.0.0.1 from a dual-stack socket
    return (mapped or address).is_loopback


async def _pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                counted: Callable[[int], None] | None = None) -> None:
    """Copy `reader` to `writer` until end of stream or an error on either, telling `counted` each chunk's size."""
    try:
        while data := await reader.read(CHUNK):
            writer.write(data)
            if counted is not None:
                counted(len(data))
            await writer.drain()
    except (ConnectionError, OSError):
        pass


class Splicer:
    """Receives handed-over browser sockets on `channel` and splices each to Viser at 127.0.0.1:`port`."""

    def __init__(self, channel: socket.socket, port: int) -> None:
        self.channel, self.port = channel, port
        self.open = 0  # browsers spliced now
        self.local = 0  # of those, the ones whose peer is a loopback address (a browser on this machine)
        self.spliced = 0  # since the start
        self.refused = 0  # handovers dropped (bad datagram, Viser unreachable)
        self.bytes_to_browsers = 0
        self.loop = asyncio.new_event_loop()
        self._tasks: set[asyncio.Task] = set()
        self.thread = threading.Thread(target=self._run, daemon=True, name="scene-splice")
        self.thread.start()

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.channel.setblocking(False)
        self.loop.add_reader(self.channel.fileno(), self._receive)
        self.loop.run_forever()

    def _receive(self) -> None:
        while True:
            try:
                request, fds, _, _ = socket.recv_fds(self.channel, MAX_REQUEST, 4)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # the service closed its end: nothing more comes
                log.debug("scene handoff channel closed: %s", exc)
                self.loop.remove_reader(self.channel.fileno())
                return
            if not request and not fds:
                self.loop.remove_reader(self.channel.fileno())
                return
            try:
                if len(fds) != 1:
                    raise HandoffError(f"{len(fds)} descriptors")
                check_request(request)
                browser = socket.socket(fileno=fds.pop())
            except (HandoffError, OSError) as exc:
                self.refused += 1
                log.warning("a handed-over scene socket was dropped: %s", exc)
                for fd in fds:
                    with contextlib.suppress(OSError):
                        socket.socket(fileno=fd).close()
                continue
            task = self.loop.create_task(self._splice(browser, request))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _splice(self, browser: socket.socket, request: bytes) -> None:
        browser.setblocking(False)
        try:
            up_reader, up_writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", self.port), 10)
        except (OSError, TimeoutError) as exc:
            self.refused += 1
            log.warning("a handed-over scene socket was dropped: Viser is not reachable (%s)", exc)
            browser.close()
            return
        local = is_loopback_peer(browser)
        b_reader, b_writer = await asyncio.open_connection(sock=browser)
        self.open += 1
        self.local += local
        self.spliced += 1
        up_writer.write(request)
        # Either side's end ends both: a WebSocket has no use for half a connection (what was read is written
        # first: closing a stream sends what it holds before its end).
        pumps = [asyncio.ensure_future(_pump(up_reader, b_writer, self._sent)),
                 asyncio.ensure_future(_pump(b_reader, up_writer))]
        try:
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        finally:
            self.open -= 1
            self.local -= local
            for pump in pumps:
                pump.cancel()
            for w in (b_writer, up_writer):
                w.close()

    def _sent(self, n: int) -> None:
        self.bytes_to_browsers += n

    def public(self) -> dict[str, int]:
        return {"open": self.open, "local": self.local, "spliced": self.spliced, "refused": self.refused,
                "bytes_to_browsers": self.bytes_to_browsers}

    async def _shutdown(self) -> None:
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self.loop.stop()

    def stop(self) -> None:
        """Close every spliced socket and end the thread."""
        with contextlib.suppress(RuntimeError):  # the loop has stopped already
            asyncio.run_coroutine_threadsafe(self._shutdown(), self.loop)
        self.thread.join(5)
        if not self.thread.is_alive():
            self.loop.close()
