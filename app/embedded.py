"""Run the service in a background thread of this process, on a free loopback port.

Used by the reach experiment and by the tests: a real uvicorn server with real sockets, so clients take the same
path as a bridge would.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import uvicorn

from app.core.config import Settings
from app.main import create_app


@dataclass
class EmbeddedServer:
    app: Any
    port: int

    @property
    def service(self) -> Any:
        return self.app.state.service

    @property
    def http_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def operator_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/operator"

    @property
    def robot_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/robot"


@contextlib.contextmanager
def run_server(settings: Settings, timeout: float = 60.0) -> Iterator[EmbeddedServer]:
    """Start `create_app(settings)` under uvicorn on 127.0.0.1 (port 0: a free one); stop it on exit."""
    app = create_app(settings)
    config = uvicorn.Config(app, host="127.0.0.1", port=settings.port, log_level="warning", lifespan="on",
                            loop=settings.event_loop,
                            ws="websockets-sansio", ws_max_size=1 << 20, ws_ping_interval=None,
                            ws_per_message_deflate=settings.ws_compression)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True, name="embody-uvicorn")
    thread.start()
    deadline = time.monotonic() + timeout
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            server.should_exit = True
            raise RuntimeError("embedded server did not start")
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield EmbeddedServer(app, port)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
