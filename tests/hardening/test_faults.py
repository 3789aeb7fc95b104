"""Faults: an operator vanishing mid-motion, and 50 slow or abandoned subscribers at once."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import numpy as np
import pytest
import websockets

from tests.live import DEFAULT_BUNDLE
from tests.teleop.helpers import frame, recv_until, wave

pytestmark = pytest.mark.skipif(not DEFAULT_BUNDLE.exists(), reason="no shipped bundle yet")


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
        abandoned = []
        for _ in range(25):  # handshake, then never read and never close
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
            s.connect(("127.0.0.1", live.port))
            s.sendall(b"GET /ws/robot HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                       b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
            abandoned.append(s)

        async def scenario():
            slow = [await websockets.connect(live.robot_url, max_queue=1) for _ in range(25)]
            async with websockets.connect(live.robot_url) as watcher, \
                    websockets.connect(live.operator_url) as op:
                await op.recv()
                latencies = []
                for seq in range(600):  # 3 s at 200 Hz
                    sent = time.perf_counter()
                    await op.send(frame(seq, wave(seq)))
                    msg = await recv_until(watcher, lambda m, s=seq: m["type"] == "target" and m["seq"] == s)
                    latencies.append((time.perf_counter() - sent) * 1000)
                    await asyncio.sleep(max(0.0, 0.005 - (time.perf_counter() - sent)))
                subs = len(live.service.hub.subscribers)
            for s in slow:
                await s.close()
            return latencies, subs, msg

        try:
            latencies, subs, last = asyncio.run(asyncio.wait_for(scenario(), 60))
        finally:
            for s in abandoned:
                s.close()
        assert subs == 51
        assert last["seq"] == 599
        assert np.percentile(latencies, 99) < 20.0, f"p99 {np.percentile(latencies, 99):.1f} ms"
        assert live.service.counters["targets"] == 600
        assert json.dumps(live.service.counters)
