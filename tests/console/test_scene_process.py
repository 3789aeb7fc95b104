"""Browsers connecting to the scene during a stream cost the control path no frame.

`embody serve` (the scene on, in its own process) runs as its own process; this test streams 200 frames/s and
waits for every frame to be accounted for on `/ws/robot` (its own target, or named superseded by a newer frame of
the same servo tick), while three scene clients in a third process connect through `/scene` at once and receive
the whole scene (the meshes: about 0.3 MB each, relayed by the web process), in `ROUNDS` rounds. How late the
servo loop's ticks run meanwhile is a benchmark's figure (bench/bench_servo.py, the console in full use), not
this test's.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import sys
import time

import httpx
import numpy as np
import pytest
import websockets

from bench.bench_latency import _angles, service
from tests.waiting import WaitTimeout, async_wait_until, wait_until

RATE = 200.0
CONNECT_AT = 1.5  # s into the stream
ROUNDS = 5  # clients connecting again and again, each time while the stream runs
PERIOD_S = 4.0  # between rounds: a round takes 0.3-1.5 s (more on a loaded machine)
SECONDS = CONNECT_AT + ROUNDS * PERIOD_S + 0.5


def _wait_scene(port: int, timeout: float = 90.0) -> str:
    def scene_path() -> str | None:
        return httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).json().get("scene_path")

    return wait_until(scene_path, timeout, interval=0.2, what="the scene's process to start")


async def _stream(port: int) -> tuple[np.ndarray, np.ndarray]:
    n = int(RATE * SECONDS)
    sent = np.zeros(n)
    got = np.full(n, np.nan)  # when the frame's target came, or the target that superseded it
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot", max_queue=None) as robot, \
            websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
        await asyncio.sleep(0.3)

        async def receive() -> None:
            async for text in robot:
                t = time.perf_counter()
                msg = json.loads(text)
                seq = msg.get("seq")
                if msg.get("type") == "target" and isinstance(seq, int) and 0 <= seq < n:
                    got[seq] = t
                    for old in msg.get("superseded") or ():
                        got[old] = t

        async def drain() -> None:
            async for _ in op:
                pass

        tasks = [asyncio.create_task(receive()), asyncio.create_task(drain())]
        start = time.perf_counter() + 0.05
        for i in range(n):
            delay = start + i / RATE - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            sent[i] = time.perf_counter()
            await op.send(json.dumps({"type": "frame", "seq": i, "angles": _angles(i, RATE)}))
        with contextlib.suppress(WaitTimeout):  # the last targets on a loaded machine; a lost one is counted below
            await async_wait_until(lambda: not np.isnan(got).any(), 5.0, interval=0.05)
        for task in tasks:
            task.cancel()
    return sent, got


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_scene_clients_connecting_mid_stream_cost_the_stream_no_frame():
    with service(viser=True) as port:
        path = _wait_scene(port)
        url = f"ws://127.0.0.1:{port}{path.rstrip('/')}"
        clients = subprocess.Popen([sys.executable, "-m", "tests.console.scene_clients", url, "3",
                                    str(CONNECT_AT + 0.35), str(ROUNDS), str(PERIOD_S)], stdout=subprocess.PIPE,
                                   text=True)
        sent, got = asyncio.run(_stream(port))
        out, _ = clients.communicate(timeout=60)
    windows = json.loads(out.strip().splitlines()[-1])
    assert len(windows) == ROUNDS
    for w in windows:
        assert all(w["complete"]) and min(w["bytes"]) >= 200_000, w  # each client got the whole scene, proxied
    lost = np.flatnonzero(np.isnan(got))
    assert lost.size == 0, f"{lost.size} frames lost (seq {lost[:5].tolist()}...{lost[-3:].tolist()})"
    for w in windows:  # the stream went on through every round: targets were sent while the clients connected
        assert ((sent >= w["start"]) & (sent <= w["end"])).sum() >= 5, w
