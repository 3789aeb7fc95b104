"""The scene's side of a handed-over browser socket (app/console/socket_splice.py): the request replayed to the
upstream, bytes both ways unread, the end of either side ending both, and a bad handover dropped without
stopping the next one."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from app.console.socket_splice import HandoffError, Splicer, check_request, is_loopback_peer

REQUEST = (b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
           b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")


class Upstream:
    """A loopback server standing in for Viser: it records what each connection sent and answers `reply`."""

    def __init__(self, reply: bytes) -> None:
        self.reply = reply
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.received: list[bytes] = []
        self.conns: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            self.conns.append(conn)
            data = b""
            while not data.endswith(b"\r\n\r\n"):
                data += conn.recv(65536)
            self.received.append(data)
            conn.sendall(self.reply)

    def close(self) -> None:
        self.listener.close()
        for c in self.conns:
            c.close()


def _browser_pair() -> tuple[socket.socket, socket.socket]:
    """A TCP connection on loopback: (the browser's end, the server's end to hand over)."""
    with socket.create_server(("127.0.0.1", 0)) as listener:
        browser = socket.create_connection(listener.getsockname())
        server_end, _ = listener.accept()
    return browser, server_end


def _recv_exactly(sock: socket.socket, n: int, timeout: float = 10.0) -> bytes:
    sock.settimeout(timeout)
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _wait(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def splice():
    reply = b"HTTP/1.1 101 Switching Protocols\r\n\r\n" + bytes(range(256)) * 4096  # 1 MiB after the head
    upstream = Upstream(reply)
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    splicer = Splicer(theirs, upstream.port)
    yield ours, splicer, upstream, reply
    splicer.stop()
    upstream.close()
    ours.close()
    theirs.close()


def test_a_handed_over_socket_is_spliced_to_the_upstream_both_ways(splice):
    ours, splicer, upstream, reply = splice
    browser, server_end = _browser_pair()
    socket.send_fds(ours, [REQUEST], [server_end.fileno()])
    server_end.close()  # the splicer holds its own descriptor: the connection stays open
    assert _recv_exactly(browser, len(reply)) == reply  # the upstream's answer and its megabyte, unchanged
    assert upstream.received == [REQUEST]  # the request replayed as it came
    browser.sendall(b"\x81\x05hello")  # the browser's bytes reach the upstream unread
    assert _wait(lambda: upstream.conns and _peek(upstream.conns[0]) == b"\x81\x05hello")
    assert splicer.public()["open"] == 1 and splicer.public()["bytes_to_browsers"] == len(reply)
    assert splicer.public()["local"] == 1  # its peer is on loopback: a browser on this machine
    upstream.conns[0].close()  # Viser ends the socket: the browser sees the end
    browser.settimeout(10)
    assert browser.recv(1) == b""
    assert _wait(lambda: splicer.public()["open"] == 0 and splicer.public()["local"] == 0)
    browser.close()


class _Peer:
    """Stands in for a socket whose peer is `address` (a remote peer cannot be made on loopback)."""

    family = socket.AF_INET6

    def __init__(self, address: object) -> None:
        self.address = address

    def getpeername(self) -> object:
        if isinstance(self.address, OSError):
            raise self.address
        return self.address


@pytest.mark.parametrize(("peer", "local"), [
    (("127.0.0.1", 5000), True), (("::1", 5000, 0, 0), True), (("::ffff:127.0.0.1", 5000, 0, 0), True),
    (("192.0.2.7", 5000), False), (("2001:db8::7", 5000, 0, 0), False), (("::ffff:192.0.2.7", 5000, 0, 0), False),
    (OSError("not connected"), False)])
def test_a_peer_is_local_only_on_a_loopback_address(peer, local):
    assert is_loopback_peer(_Peer(peer)) is local  # type: ignore[arg-type]


def _peek(conn: socket.socket) -> bytes:
    conn.settimeout(0.2)
    try:
        return conn.recv(7, socket.MSG_PEEK)
    except TimeoutError:
        return b""


def test_the_browser_closing_ends_its_upstream_connection(splice):
    ours, splicer, upstream, reply = splice
    browser, server_end = _browser_pair()
    socket.send_fds(ours, [REQUEST], [server_end.fileno()])
    server_end.close()
    assert _recv_exactly(browser, len(reply)) == reply
    browser.close()
    assert _wait(lambda: splicer.public()["open"] == 0)
    upstream.conns[0].settimeout(10)
    assert upstream.conns[0].recv(1) == b""  # the end went on to the upstream


@pytest.mark.parametrize("request_, fds", [
    (b"POST / HTTP/1.1\r\nUpgrade: websocket\r\n\r\n", 1),  # not a GET
    (b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", 1),  # not an upgrade
    (REQUEST + REQUEST, 1),  # two requests
    (REQUEST, 0),  # no descriptor
    (REQUEST, 2),  # two descriptors
])
def test_a_bad_handover_is_dropped_and_the_next_one_is_served(splice, request_, fds):
    ours, splicer, upstream, reply = splice
    extra = [_browser_pair() for _ in range(fds)]
    if fds:
        socket.send_fds(ours, [request_], [s.fileno() for _, s in extra])
    else:
        ours.send(request_)
    assert _wait(lambda: splicer.public()["refused"] == 1)
    for browser, server_end in extra:
        server_end.close()
        browser.settimeout(10)
        assert browser.recv(1) == b""  # nobody holds the dropped connection: it ends
        browser.close()
    browser, server_end = _browser_pair()
    socket.send_fds(ours, [REQUEST], [server_end.fileno()])
    server_end.close()
    assert _recv_exactly(browser, len(reply)) == reply
    assert splicer.public()["spliced"] == 1
    browser.close()


def test_an_unreachable_upstream_drops_the_socket():
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    listener.close()  # nothing listens there now
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    splicer = Splicer(theirs, port)
    try:
        browser, server_end = _browser_pair()
        socket.send_fds(ours, [REQUEST], [server_end.fileno()])
        server_end.close()
        browser.settimeout(10)
        assert browser.recv(1) == b""
        assert _wait(lambda: splicer.public()["refused"] == 1)
        browser.close()
    finally:
        splicer.stop()
        ours.close()
        theirs.close()


@pytest.mark.parametrize("request_", [b"", b"GET /", b"HTTP/1.1 200 OK\r\n\r\n", REQUEST[:-2]])
def test_check_request_refuses_what_is_not_one_upgrade_head(request_):
    with pytest.raises(HandoffError):
        check_request(request_)


def test_check_request_takes_a_browsers_upgrade():
    check_request(REQUEST)
    check_request(REQUEST.replace(b"Upgrade: websocket", b"upgrade: WebSocket"))
