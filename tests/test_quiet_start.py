"""A fresh `embody serve` is quiet: it says where it listens, which model is active and which driver the servo loop
runs, and nothing about requests nobody made (no warm-up request's 404, no probe's 422, no line for the request
the scene's relay makes to Viser on a browser's behalf), no warning, no error.

Each case starts the real command as a user does, in a process of its own, and reads everything it prints from
the start until a few seconds after it is up."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[1]
#: how long the output is read after the service (and the scene, where it runs) is up
QUIET_S = 3.0
#: what an HTTP request in uvicorn's log looks like (`"GET /path HTTP/1.1" 404`, `"WebSocket /ws/..."`)
REQUEST = re.compile(r'"(GET|POST|PUT|PATCH|DELETE|HEAD|OPTIONS|WebSocket) /')


class Output:
    """A process's stdout and stderr (merged), line by line, read on a thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def has(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def join(self) -> None:
        self._thread.join(timeout=30)


@pytest.mark.parametrize("scene", [False, True], ids=["no-viser", "with-scene"])
def test_a_fresh_serve_logs_its_addresses_model_and_driver_and_no_request_nobody_made(tmp_path, scene):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "EMBODY_RECORDINGS_DIR": str(tmp_path / "recordings")}
    for name in ("EMBODY_MODELS_DIR", "EMBODY_MODEL", "EMBODY_DEMO", "EMBODY_DRIVER"):  # the shipped defaults
        env.pop(name, None)
    args = ["--port", "0", "--viser-port", "0"] if scene else ["--no-viser", "--port", "0"]
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    out = Output(proc)
    try:
        wait_until(lambda: out.has("Application startup complete") or proc.poll() is not None, timeout=240,
                   what="the service up")
        if scene:
            wait_until(lambda: out.has("scene ready") or proc.poll() is not None, timeout=120, what="the scene up")
        assert proc.poll() is None, "\n".join(out.lines)
        if scene:  # one request of ours: the scene's page, which the web process fetches from Viser
            port = re.search(r"console http://127\.0\.0\.1:(\d+)", out.lines[0]).group(1)
            assert httpx.get(f"http://127.0.0.1:{port}/scene/", timeout=60).status_code == 200
        time.sleep(QUIET_S)  # what a fresh start prints unasked comes in these seconds, or not at all
        before_stop = len(out.lines)
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        out.join()
    lines = out.lines[:before_stop]  # what it printed while it ran, not its shutdown
    started = lines[: next(i for i, line in enumerate(lines) if "Application startup complete" in line) + 1]
    text = "\n".join(lines)
    first = lines[0]
    assert re.fullmatch(r"embody: console http://127\.0\.0\.1:\d+  scene http://127\.0\.0\.1:\d+/scene/  "
                        r"docs http://127\.0\.0\.1:\d+/docs", first), text
    assert any(re.search(r"active model [0-9a-f]{12} \(default\.safetensors\)", line) for line in started), text
    assert any(re.search(r"servo loop: \d+ Hz on SimGen3, priority (fifo|nice|normal)", line) for line in started), \
        text
    requests = [line for line in lines if REQUEST.search(line) or "httpx" in line]
    ours = ['"GET /scene/ HTTP/1.1" 200'] if scene else []
    assert [r for r in requests if not any(o in r for o in ours)] == [], f"requests nobody made: {requests}"
    assert len(requests) == len(ours), requests
    noisy = [line for line in lines if re.search(r"WARNING|ERROR|Traceback|\b404\b|\b422\b", line)
             and "real-time priority refused" not in line]  # a machine that does not permit FIFO says so once
    assert not noisy, noisy
    if scene:
        assert any("scene ready at /scene/" in line for line in lines), text
        assert not any("viser" in line.lower() and "http" in line.lower() for line in lines), \
            f"Viser's own address shown: {text}"
