"""`embody serve`'s listening socket: every connection it accepts sends small messages without Nagle's delay."""

from __future__ import annotations

import asyncio
import socket

from app.serve import listen_socket


def test_connections_accepted_on_the_serve_socket_have_tcp_nodelay():
    async def scenario() -> int:
        accepted: asyncio.Future[int] = asyncio.get_running_loop().create_future()

        class Probe(asyncio.Protocol):
            def connection_made(self, transport: asyncio.BaseTransport) -> None:
                sock = transport.get_extra_info("socket")
                accepted.set_result(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
                transport.close()

        sock = listen_socket("127.0.0.1", 0)
        server = await asyncio.get_running_loop().create_server(Probe, sock=sock)
        try:
            port = sock.getsockname()[1]
            _, writer = await asyncio.open_connection("127.0.0.1", port)
            value = await asyncio.wait_for(accepted, 5)
            writer.close()
            return value
        finally:
            server.close()
            await server.wait_closed()

    assert asyncio.run(scenario()) != 0


def test_a_port_in_use_is_an_os_error_and_port_zero_is_a_free_port():
    first = listen_socket("127.0.0.1", 0)
    try:
        port = first.getsockname()[1]
        assert port != 0
        try:
            listen_socket("127.0.0.1", port).close()
        except OSError:
            pass
        else:
            raise AssertionError("a second socket bound the port in use")
    finally:
        first.close()
