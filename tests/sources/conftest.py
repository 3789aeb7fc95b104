"""Fixtures for the motion-source tests: a small operator-socket server and MCAP/BVH file builders."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from app.wire.messages import OperatorFrame


@dataclass
class FakeOperatorServer:
    """A websockets server speaking the /ws/operator protocol: validates frames, answers errors."""

    token: str | None = None
    frames: list[tuple[float, dict[str, Any]]] = field(default_factory=list)  # (perf_counter, frame)
    hellos: list[dict[str, Any]] = field(default_factory=list)
    connections: int = 0
    port: int = 0
    _loop: asyncio.AbstractEventLoop | None = None
    _server: Any = None
    _conns: list[Any] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/operator"

    async def _handler(self, ws: Any) -> None:
        if self.token is not None:
            auth = ws.request.headers.get("Authorization", "")
            if auth != f"Bearer {self.token}" and f"token={self.token}" not in ws.request.path:
                await ws.close(1008, "missing or wrong API token")
                return
        self.connections += 1
        self._conns.append(ws)
        await ws.send(json.dumps({"type": "welcome", "active": True}))
        await ws.send(json.dumps({"type": "status", "note": "an unknown type the client must ignore"}))
        async for raw in ws:
            now = time.perf_counter()
            msg = json.loads(raw)
            if msg.get("type") == "hello":
                self.hellos.append(msg)
                await ws.send(json.dumps({"type": "welcome", "active": True}))
                continue
            try:
                frame = OperatorFrame.model_validate(msg)
            except ValidationError as exc:
                await ws.send(json.dumps({"type": "error", "seq": msg.get("seq"), "detail": str(exc)[:200]}))
                continue
            self.frames.append((now, frame.model_dump()))
            if frame.angles[0] > 50.0:  # a rule of this test server, to exercise error collection
                await ws.send(json.dumps({"type": "error", "seq": frame.seq, "detail": "test: girdle too high"}))

    def drop_connections(self) -> None:
        """Close every client socket (the server keeps listening): clients must reconnect."""
        async def close_all() -> None:
            for ws in list(self._conns):
                await ws.close(1011, "test drop")
            self._conns.clear()

        assert self._loop is not None
        asyncio.run_coroutine_threadsafe(close_all(), self._loop).result(5)


@pytest.fixture
def operator_server():
    """A FakeOperatorServer on a free loopback port, run in its own thread."""
    from websockets.asyncio.server import serve

    server = FakeOperatorServer()
    started = threading.Event()
    stop: list[asyncio.Event] = []

    def run() -> None:
        async def main() -> None:
            server._loop = asyncio.get_running_loop()
            async with serve(server._handler, "127.0.0.1", 0, compression=None) as s:
                server.port = s.sockets[0].getsockname()[1]
                stop.append(asyncio.Event())
                started.set()
                await stop[0].wait()

        asyncio.run(main())

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert started.wait(10)
    yield server
    server._loop.call_soon_threadsafe(stop[0].set)
    thread.join(5)


def write_operator_mcap(path: Path, frames: list[dict[str, Any]], *, extra_topics: bool = True,
                        chunk_size: int = 1024 * 1024) -> Path:
    """An MCAP recording as app/recording/topics.py documents: JSON messages, a JSON schema per channel."""
    from mcap.writer import Writer

    from app.recording.topics import META, OPERATOR_FRAME

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        w.start(profile="", library="embody tests")
        frame_schema = w.register_schema(
            name="OperatorFrame", encoding="jsonschema",
            data=json.dumps({**OperatorFrame.model_json_schema(),
                             "properties": {**OperatorFrame.model_json_schema()["properties"],
                                            "recv_t": {"type": "number"}}}).encode())
        frame_channel = w.register_channel(topic=OPERATOR_FRAME, message_encoding="json", schema_id=frame_schema)
        if extra_topics:
            meta_schema = w.register_schema(name="Meta", encoding="jsonschema",
                                            data=json.dumps({"type": "object"}).encode())
            meta = w.register_channel(topic=META, message_encoding="json", schema_id=meta_schema)
            w.add_message(meta, log_time=1, publish_time=1, data=json.dumps({"name": "test"}).encode())
        for k, msg in enumerate(frames):
            ns = int(1_000_000_000 + k * 1e7)
            w.add_message(frame_channel, log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
        w.finish()
    return path
