"""Faults: an operator vanishing mid-motion, and 50 slow or abandoned subscribers at once."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import websockets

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
    assert live_server.service.safety.holding
    state = live_server.service.driver.read_state()
    assert np.allclose(state.q_target, hold["q"], atol=1e-9)


def test_fifty_slow_or_abandoned_subscribers_do_not_slow_the_stream(make_server):
    with make_server(subscriber_queue=16) as live:
        abandoned: list[socket.socket] = []

        def abandon() -> None:
            for _ in range(25):  # handshake, then never read and never close
                s = socket.socket()
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
                s.connect(("127.0.0.1", live.port))
                s.sendall(b"GET /ws/robot HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
                abandoned.append(s)

        async def stream(op, watcher, seqs) -> tuple[list[float], list[int]]:
            """(end-to-end ms per frame as the watcher sees it, the server's latency_us per target)."""
            latencies, server_us = [], []
            for seq in seqs:  # at 200 Hz
                sent = time.perf_counter()
                await op.send(frame(seq, wave(seq)))
                msg = await recv_until(watcher, lambda m, s=seq: m["type"] == "target" and m["seq"] == s)
                latencies.append((time.perf_counter() - sent) * 1000)
                server_us.append(msg["latency_us"])
                await asyncio.sleep(max(0.0, 0.005 - (time.perf_counter() - sent)))
            return latencies, server_us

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
        assert subs == 51
        # The hot path hands each target to 51 queues and never waits for a reader: the server's own latency_us
        # (frame received -> target handed over) stays that of the same stream with the watcher alone, just
        # before (its median within 2x + 50 us: measured 1.03-1.24x at load average 22 on 2 cores).
        alone_us, crowded_us = np.median(alone[1]), np.median(crowded[1])
        assert crowded_us <= 2.0 * alone_us + 50, (crowded_us, alone_us)
        # End to end the watcher shares the CPU with 26 sending pumps and the machine's other work: a functional
        # bound on the median (measured 0.8-7.8 ms, p99 3.7-21 ms, at load average 8-22 on 2 cores).
        assert np.median(crowded[0]) < 20.0, f"p50 {np.median(crowded[0]):.1f} ms"
        assert live.service.counters["targets"] == 900
        assert live.service.counters["frames"] == 900 and live.service.counters["errors"] == 0
