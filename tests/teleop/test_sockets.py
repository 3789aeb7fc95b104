"""The two WebSockets against a real uvicorn server on a free loopback port."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest
import websockets

from tests.live import DEFAULT_BUNDLE, fresh_status
from tests.teleop.helpers import NEUTRAL, covered, frame, recv_json, recv_until, send_paced, wave
from tests.waiting import async_wait_until


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 60))


def _within_limits(service, q) -> bool:
    lo, hi = service.description.limits()
    return bool(np.all(np.asarray(q) >= lo) and np.all(np.asarray(q) <= hi))


def test_frames_become_safe_targets_for_subscribers(live_server):
    async def scenario():
        async with websockets.connect(live_server.robot_url) as robot, \
                websockets.connect(live_server.operator_url) as op:
            welcome = await recv_json(op)
            assert welcome["type"] == "welcome"
            for seq in range(20):  # back to back: frames of one servo tick supersede each other
                await op.send(frame(seq, wave(seq)))
            targets = []
            while not targets or targets[-1]["seq"] < 19:
                msg = await recv_json(robot)
                if msg["type"] == "target":
                    targets.append(msg)
            return targets

    targets = run(scenario())
    assert covered(targets) == list(range(20))  # every frame mapped, or superseded by a newer one of its tick
    for t in targets:
        assert len(t["q"]) == 7 and len(t["q_raw"]) == 7
        assert len(t["tool"]["xyz"]) == 3 and len(t["tool"]["quat_wxyz"]) == 4
        assert isinstance(t["latency_us"], int) and t["latency_us"] >= 0
        assert isinstance(t["safety"], list)
        assert _within_limits(live_server.service, t["q"])
    assert any("soft_start" in a for a in targets[0]["safety"])  # the first target ramps, it does not jump
    # how long they take is the latency bench's to measure (bench/RESULTS.md), not a unit test's


BAD_INPUTS = [
    ("not json at all", "not valid JSON"),
    ("[1, 2, 3]", "JSON object"),
    (json.dumps({"type": "frame", "seq": 5, "angles": [0.0] * 11}), "angles"),
    (json.dumps({"type": "frame", "seq": 6, "angles": [0.0] * 11 + ["x"]}), "angles"),
    ('{"type": "frame", "seq": 7, "angles": [0,0,0,0,0,0,0,0,0,0,0,NaN]}', "not finite"),
    ('{"type": "frame", "seq": 8, "angles": [0,0,0,0,0,0,0,0,0,0,0,Infinity]}', "not finite"),
    (json.dumps({"type": "frame", "seq": 9, "angles": NEUTRAL[:3] + [400.0] + NEUTRAL[4:]}), "plausible"),
    (json.dumps({"type": "frame", "angles": NEUTRAL}), "seq"),
    (json.dumps({"type": "teleport", "seq": 10}), "unknown message type"),
    (json.dumps({"type": "frame", "seq": 11, "angles": NEUTRAL, "extra": 1}), "extra"),
]


def test_every_bad_input_is_answered_and_the_connection_stays_open(live_server):
    async def scenario():
        async with websockets.connect(live_server.operator_url) as op:
            await recv_json(op)  # welcome
            await op.send(frame(0))
            await async_wait_until(lambda: live_server.service.counters["targets"] >= 1)
            before = (await asyncio.to_thread(fresh_status, live_server.service)).target  # what the loop follows
            replies = []
            for text, _ in BAD_INPUTS:
                await op.send(text)
                replies.append(await recv_until(op, lambda m: m["type"] == "error"))
            await op.send(b"\x00\x01binary")
            replies.append(await recv_until(op, lambda m: m["type"] == "error"))
            await op.send(json.dumps({"type": "frame", "seq": 99, "angles": NEUTRAL, "pad": "x" * 10_000}))
            replies.append(await recv_until(op, lambda m: m["type"] == "error"))
            after = (await asyncio.to_thread(fresh_status, live_server.service)).target
            await op.send(frame(100))  # still open and serving
            await async_wait_until(lambda: live_server.service.counters["targets"] >= 2)
            return replies, before, after

    replies, before, after = run(scenario())
    for (text, needle), reply in zip(BAD_INPUTS, replies, strict=False):
        assert needle.lower() in reply["detail"].lower(), (text, reply)
    assert replies[2]["seq"] == 5 and replies[6]["seq"] == 9  # the seq is echoed when known
    assert "binary" in replies[len(BAD_INPUTS)]["detail"]
    assert "exceeds the limit" in replies[-1]["detail"]
    assert before is not None and before == after, "bad frames changed what the robot follows"
    assert live_server.service.counters["targets"] >= 2


def test_second_operator_is_refused_then_takes_over_and_first_is_told(live_server):
    async def scenario():
        async with websockets.connect(live_server.operator_url) as first:
            assert (await recv_json(first))["type"] == "welcome"
            async with websockets.connect(live_server.operator_url) as second:
                refusal = await recv_json(second)
                await second.send(frame(1))
                not_active = await recv_json(second)
                await second.send(json.dumps({"type": "hello", "takeover": True, "name": "second"}))
                told = await recv_until(first, lambda m: m["type"] == "event")
                welcome = await recv_until(second, lambda m: m["type"] == "welcome")
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    await asyncio.wait_for(first.recv(), 2)
                await second.send(frame(2))
                return refusal, not_active, told, welcome, closed.value

    refusal, not_active, told, welcome, closed = run(scenario())
    assert refusal["type"] == "error" and "takeover" in refusal["detail"]
    assert "not the active operator" in not_active["detail"]
    assert told["kind"] == "operator" and "second" in told["detail"]
    assert welcome["took_over"]
    assert closed.rcvd.code == 4001


def test_several_subscribers_all_receive_every_target(live_server):
    async def scenario():
        subs = [await websockets.connect(live_server.robot_url) for _ in range(5)]
        try:
            async with websockets.connect(live_server.operator_url) as op:
                await recv_json(op)
                await send_paced(op, [frame(seq, wave(seq)) for seq in range(30)], 100.0)
                seen = []
                for sub in subs:
                    targets: list[dict] = []
                    while not targets or targets[-1]["seq"] < 29:
                        msg = await recv_json(sub)
                        if msg["type"] == "target":
                            targets.append(msg)
                    seen.append(targets)
                return seen
        finally:
            for sub in subs:
                await sub.close()

    seen = run(scenario())
    for targets in seen:
        assert covered(targets) == list(range(30))
        assert targets == seen[0]  # every subscriber got the same targets


def _stalled_subscriber(port: int):
    """A /ws/robot client that completes the handshake and then never reads, with a tiny receive buffer."""
    import base64
    import os
    import socket

    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws/robot HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    assert b"101" in sock.recv(1024)
    return sock


def test_slow_subscriber_drops_its_own_oldest_and_does_not_slow_others(make_server):
    N = 12_000  # ~5 MB of targets: more than loopback socket buffers hold for a reader that never reads
    # a tick every 0.5 ms and a frame for each: one target per frame, as fast as the loop goes
    with make_server(subscriber_queue=8, max_frame_rate_hz=100_000, control_rate_hz=2000) as live:
        stalled = _stalled_subscriber(live.port)

        async def scenario():
            async with websockets.connect(live.robot_url) as fast, websockets.connect(live.operator_url) as op:
                await recv_json(op)
                t0 = time.perf_counter()
                got = []

                async def read():
                    while not got or got[-1]["seq"] < N - 1:
                        msg = await recv_json(fast, 5)
                        if msg["type"] == "target":
                            got.append(msg)

                reader = asyncio.create_task(read())
                await send_paced(op, [frame(seq, wave(seq)) for seq in range(N)], 2000.0)
                await reader
                dropped = sorted(s.dropped for s in live.service.hub.subscribers)
                return got, time.perf_counter() - t0, dropped

        try:
            got, elapsed, dropped = run(scenario())
        finally:
            stalled.close()
        assert covered(got) == list(range(N)), "the reading subscriber lost targets"
        assert elapsed < 30
        assert len(dropped) == 2
        assert dropped[0] == 0 and dropped[-1] > 0, dropped  # only the stalled one dropped (its own oldest)


def test_disconnect_frees_the_slot_and_reconnect_drives_again(live_server):
    async def scenario():
        async with websockets.connect(live_server.operator_url) as op:
            await recv_json(op)
            await op.send(frame(0))
            await async_wait_until(lambda: live_server.service.counters["targets"] >= 1)
        await async_wait_until(lambda: not live_server.service.live.source.connected, what="the slot freed")
        connected_after_close = live_server.service.live.source.connected
        async with websockets.connect(live_server.operator_url) as op:
            welcome = await recv_json(op)
            await op.send(frame(1))
            await async_wait_until(lambda: live_server.service.counters["targets"] >= 2)  # it drives again
        return connected_after_close, welcome

    connected_after_close, welcome = run(scenario())
    assert connected_after_close is False
    assert welcome["type"] == "welcome"


def test_watchdog_holds_within_200ms_when_frames_stop(live_server):
    async def scenario():
        async with websockets.connect(live_server.robot_url) as robot, \
                websockets.connect(live_server.operator_url) as op:
            await recv_json(op)
            for seq in range(10):
                await op.send(frame(seq, wave(seq)))
                await asyncio.sleep(0.01)
            last_sent = time.perf_counter()
            hold = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "watchdog_hold")
            return time.perf_counter() - last_sent, hold

    delay, hold = run(scenario())
    assert 0.15 <= delay <= 0.35, delay  # 200 ms timeout, checked every tick, plus loopback
    assert live_server.service.arm.holding
    assert len(hold["q"]) == 7


def test_estop_refuses_targets_until_reset_then_soft_starts(live_server):
    import httpx

    async def scenario():
        async with websockets.connect(live_server.robot_url) as robot, \
                websockets.connect(live_server.operator_url) as op:
            await recv_json(op)
            await op.send(frame(0))
            await recv_until(robot, lambda m: m["type"] == "target")
            async with httpx.AsyncClient(base_url=live_server.http_url) as http:
                assert (await http.post("/api/robot/estop")).status_code == 200
                estop_event = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "estop")
                await asyncio.sleep(0.05)  # the loop's status after the e-stop
                held_q = live_server.service.arm.last_command.copy()
                await op.send(frame(1, wave(50)))
                refused = await recv_until(robot, lambda m: m["type"] == "target")
                assert (await http.post("/api/robot/reset")).status_code == 200
                reset_event = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "reset")
                await op.send(frame(2, wave(50)))
                after = await recv_until(robot, lambda m: m["type"] == "target")
                return estop_event, held_q, refused, reset_event, after

    estop_event, held_q, refused, reset_event, after = run(scenario())
    assert "refused_estop" in refused["safety"]
    assert np.allclose(refused["q"], held_q)
    assert "soft_start" in after["safety"]


def test_atomic_model_switch_under_a_running_stream(live_server, tmp_path):
    """Stream at 200 Hz while another bundle is activated: every frame is accounted for (mapped, or superseded by
    a newer one of the same servo tick), each target served whole by the old or the new model."""
    import httpx

    from app.learning.bundle import load_bundle
    from app.learning.fast_inference import FastPipeline
    from tests.teleop.helpers import perturbed_bundle

    service = live_server.service
    new_path = service.settings.models_dir / "other.safetensors"
    new_id = perturbed_bundle(DEFAULT_BUNDLE, new_path, scale=0.2)
    old = FastPipeline(load_bundle(DEFAULT_BUNDLE))
    new = FastPipeline(load_bundle(new_path))
    n = 300

    async def scenario():
        async with websockets.connect(live_server.robot_url) as robot, \
                websockets.connect(live_server.operator_url) as op:
            await recv_json(op)

            async def stream():
                await send_paced(op, [frame(seq, wave(seq)) for seq in range(n)], 200.0)

            async def switch():
                await asyncio.sleep(0.5)
                async with httpx.AsyncClient(base_url=live_server.http_url) as http:
                    r = await http.post(f"/api/models/{new_id}/activate")
                    assert r.status_code == 200

            targets, switch_event = {}, None
            streaming = asyncio.gather(stream(), switch())
            while n - 1 not in targets:
                msg = await recv_json(robot, 5)
                if msg["type"] == "target":
                    assert msg["seq"] not in targets
                    targets[msg["seq"]] = msg
                elif msg["kind"] == "model_switch":
                    switch_event = msg
            await streaming
            return targets, switch_event

    targets, switch_event = run(scenario())
    assert sorted(covered(list(targets.values()))) == list(range(n)), "a frame was lost"
    assert switch_event is not None and switch_event["model"] == new_id
    served_by = []
    for seq in sorted(targets):
        raw = np.array(targets[seq]["q_raw"])
        angles = np.array(wave(seq))
        if np.allclose(raw, old(angles), atol=1e-9):
            served_by.append("old")
        elif np.allclose(raw, new(angles), atol=1e-9):
            served_by.append("new")
        else:
            served_by.append("neither")
    assert "neither" not in served_by
    switch_at = served_by.index("new")
    assert served_by[:switch_at] == ["old"] * switch_at
    assert served_by[switch_at:] == ["new"] * (len(served_by) - switch_at)


def test_sockets_require_the_token_when_one_is_set(make_server):
    with make_server(host="0.0.0.0", api_token="tok") as live:
        async def scenario():
            with pytest.raises(websockets.InvalidStatus):
                async with websockets.connect(live.operator_url) as ws:
                    await ws.recv()
            async with websockets.connect(live.operator_url + "?token=tok") as ws:
                assert (await recv_json(ws))["type"] == "welcome"
            async with websockets.connect(live.robot_url,
                                          additional_headers={"Authorization": "Bearer tok"}) as ws:
                await ws.close()

        run(scenario())
