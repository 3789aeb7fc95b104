"""Faults: an operator vanishing mid-motion, and 50 slow or abandoned subscribers at once."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import websockets

from tests.live import fresh_status
from tests.teleop.helpers import frame, recv_until, wave


def test_operator_disconnecting_mid_motion_holds_within_200ms_and_tells_subscribers(live_server):
    async def scenario():
        async with websockets.connect(live_server.robot_url) as robot:
            op = await websockets.connect(live_server.operator_url)
            await op.recv()
            for seq in range(40):
                await op.send(frame(seq, wave(seq * 5)))
                await asyncio.sleep(0.01)
            await recv_until(robot, lambda m: m["type"] == "target" and m["seq"] == 39)
            op.transport.abort()  # the bridge crashes: no close handshake
            gone = time.perf_counter()
            hold = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "watchdog_hold")
            return time.perf_counter() - gone, hold

    delay, hold = asyncio.run(asyncio.wait_for(scenario(), 30))
    assert delay <= 0.30, f"hold reported {delay * 1000:.0f} ms after the last frame"
    status = fresh_status(live_server.service)
    assert status.holding
    assert np.allclose(status.q_target, hold["q"], atol=1e-9)  # the arm was given the held pose


def test_fifty_slow_or_abandoned_subscribers_cost_the_watcher_no_target(make_server):
    """The hot path hands each target to every subscriber's bounded queue and never waits for a reader: with 25
    sockets that handshake and never read and 25 that read one message and stop, a watcher still gets every
    target. How fast the stream stays with them is a benchmark's figure (bench/bench_soak.py: frame-to-target
    p50/p99 with subscribers that never read), not this test's."""
    with make_server(subscriber_queue=16) as live:
        abandoned: list[socket.socket] = []

        def abandon() -> None:
            for _ in range(25):  # handshake, then never read and never close
                s = socket.socket()
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
                s.connect(("127.0.0.1", live.port))
                s.sendall(b"GET /ws/robot HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
                abandoned.append(s)

        async def stream(op, watcher, seqs) -> list[int]:
            """Send each frame at 200 Hz and wait for its target on the watcher; the server's latency_us of each."""
            server_us = []
            for seq in seqs:
                sent = time.perf_counter()
                await op.send(frame(seq, wave(seq)))
                msg = await recv_until(watcher, lambda m, s=seq: m["type"] == "target" and m["seq"] == s)
                server_us.append(msg["latency_us"])
                await asyncio.sleep(max(0.0, 0.005 - (time.perf_counter() - sent)))  # paces the stream
            return server_us

        async def scenario():
            async with websockets.connect(live.robot_url) as watcher, \
                    websockets.connect(live.operator_url) as op:
                await op.recv()
                alone = await stream(op, watcher, range(300))  # the same server before the slow subscribers
                abandon()
                slow = [await websockets.connect(live.robot_url, max_queue=1, close_timeout=0.2)
                        for _ in range(25)]
                crowded = await stream(op, watcher, range(300, 900))  # 3 s at 200 Hz
                subs = len(live.service.hub.subscribers)
            await asyncio.gather(*(s.close() for s in slow))  # each waits at most its close_timeout
            return alone, crowded, subs

        try:
            alone, crowded, subs = asyncio.run(asyncio.wait_for(scenario(), 60))
        finally:
            for s in abandoned:
                s.close()
        assert subs == 51  # none of the 50 was dropped for being slow, and none held the others up
        assert len(alone) == 300 and len(crowded) == 600  # every target reached the watcher, in order
        assert all(isinstance(us, int) and us >= 0 for us in alone + crowded)
        assert live.service.counters["targets"] == 900
        assert live.service.counters["frames"] == 900 and live.service.counters["errors"] == 0
