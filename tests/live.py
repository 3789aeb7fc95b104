"""A real uvicorn server in-process on a free loopback port, for WebSocket and end-to-end tests."""

from __future__ import annotations

import contextlib
import shutil
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import uvicorn

from app.core.paths import ROOT

DEFAULT_BUNDLE = ROOT / "models" / "default.safetensors"


@dataclass
class LiveServer:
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


def server_settings(tmp_path: Path, **overrides: Any) -> Any:
    """Settings for a test server: its own models and recordings folders (the shipped bundle copied in)."""
    from app.core.config import Settings

    models = tmp_path / "models"
    models.mkdir(exist_ok=True)
    if DEFAULT_BUNDLE.exists() and not (models / "default.safetensors").exists():
        shutil.copy(DEFAULT_BUNDLE, models / "default.safetensors")
    recordings = tmp_path / "recordings"
    recordings.mkdir(exist_ok=True)
    values = {"port": 0, "viser": False, "models_dir": models, "recordings_dir": recordings}
    values.update(overrides)
    return Settings(**values)


@contextlib.contextmanager
def run_server(settings: Any, driver: Any = None, timeout: float = 20.0) -> Iterator[LiveServer]:
    from app.teleop.app import create_app

    app = create_app(settings, driver=driver)
    config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on",
                            ws_max_size=1 << 20, ws_ping_interval=None)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True, name="test-uvicorn")
    thread.start()
    deadline = time.monotonic() + timeout
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("test server did not start")
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield LiveServer(app, port)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
