"""`embody serve` as a user starts it: the console entry point in a subprocess, on a port from the OS."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time

import httpx
import pytest
import websockets

from app.core.paths import ROOT
from tests.live import require_default_bundle
from tests.waiting import wait_until


def _env(tmp_path, **extra: str) -> dict[str, str]:
    models = tmp_path / "models"
    models.mkdir(exist_ok=True)
    (models / "default.safetensors").write_bytes(require_default_bundle().read_bytes())
    return {**os.environ, "OMP_NUM_THREADS": "1", "EMBODY_MODELS_DIR": str(models),
            "EMBODY_RECORDINGS_DIR": str(tmp_path / "recordings"), "EMBODY_DATA_DIR": str(tmp_path / "data"),
            **extra}


def _start(args: list[str], env: dict[str, str]) -> tuple[subprocess.Popen, int]:
    """Start `embody serve ARGS --port 0` and read the port it bound from the line it prints."""
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", "0", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 90
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        match = re.search(r"embody: console http://127\.0\.0\.1:(\d+)", line)
        if match:
            return proc, int(match.group(1))
    proc.kill()
    raise AssertionError("embody serve did not report its port:\n" + "".join(seen))


def _stop(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.timeout(180)
def test_serve_demo_drives_the_robot_on_a_port_from_the_os(tmp_path):
    """`embody serve --demo` (the Dockerfile's command, without the scene): the demo operator connects to the
    port the server bound and streams; targets reach a subscriber; Ctrl-C stops it cleanly."""
    proc, port = _start(["--demo", "--no-viser"], _env(tmp_path))
    try:
        assert port != 0
        base = f"http://127.0.0.1:{port}"

        def connected() -> dict | None:
            operator = httpx.get(base + "/api/health").json()["operator"]
            return operator if operator.get("connected") else None

        operator = wait_until(connected, 30, interval=0.2, what="the demo operator to connect")
        assert operator.get("connected") and "demo" in operator.get("name", ""), operator

        async def targets():
            async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot") as robot:
                seqs = []
                while len(seqs) < 30:
                    msg = json.loads(await asyncio.wait_for(robot.recv(), 5))
                    if msg["type"] == "target":
                        seqs.append(msg["seq"])
                return seqs

        seqs = asyncio.run(targets())
        assert seqs == list(range(seqs[0], seqs[0] + 30))  # the demo's consecutive frames, none lost
    finally:
        rc = _stop(proc)
    rest = proc.stdout.read()
    assert rc in (0, 130), rest  # 130: the interrupt re-raised once uvicorn has shut down, as for Ctrl-C
    assert "Application shutdown complete" in rest and "Traceback" not in rest, rest


def test_serve_refuses_a_mistake_with_one_line_and_no_traceback(tmp_path, monkeypatch, capsys):
    from app.cli import main

    for key, value in _env(tmp_path).items():
        if key.startswith("EMBODY_"):
            monkeypatch.setenv(key, value)
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        for args, needle in ((["--host", "0.0.0.0"], "API token is required"), (["--robot", "ur5"], "ur5"),
                             (["--port", str(port)], f"cannot listen on 127.0.0.1:{port}")):
            assert main(["serve", "--no-viser", *args]) == 2, args
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and err[0].startswith("embody serve:") and needle in err[0], err
