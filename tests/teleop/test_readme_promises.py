"""What the docs promise about the sockets and settings (docs/api.md, docs/configuration.md, the bridge guide),
each against a real server: the 2,000 frames/s flood limit, messages over 1 MiB closed with 1009, `/ws/robot`
refusing a client without the token, and `EMBODY_<NAME>` settings from the environment reaching the service
(smoothing, permessage-deflate, the watchdog)."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest
import websockets

from app.learning.bundle import load_bundle
from app.learning.fast_inference import TorchPipeline
from tests.live import DEFAULT_BUNDLE, run_server, server_settings
from tests.teleop.helpers import NEUTRAL, frame, recv_json, recv_until, wave


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 60))


async def _flood(live, n: int) -> tuple[set[int], set[int], float, dict]:
    """Send n frames back to back: (seqs served: passed on to the servo loop, which maps the newest of each tick,
    seqs refused as a flood, seconds until each frame was answered one way or the other, the target of one paced
    frame sent after a pause)."""
    async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
        await recv_json(op)
        t0 = time.perf_counter()
        for seq in range(n):
            await op.send(frame(seq, wave(seq)))
        served, refused = set(), set()

        async def targets():
            while len(served) + len(refused) < n:
                msg = await recv_json(robot, 10)
                if msg["type"] == "target":  # a frame the loop mapped, and those of its tick it superseded
                    served.update([msg["seq"], *(msg.get("superseded") or ())])

        async def errors():
            while len(served) + len(refused) < n:
                try:
                    msg = await recv_json(op, 0.5)
                except TimeoutError:
                    continue
                assert msg["type"] == "error" and "flood" in msg["detail"], msg
                assert f"{live.service.settings.max_frame_rate_hz:.0f} frames/s" in msg["detail"], msg
                refused.add(msg["seq"])

        await asyncio.gather(targets(), errors())
        elapsed = time.perf_counter() - t0
        await asyncio.sleep(0.3)  # the bucket refills: the same socket serves again
        await op.send(frame(n, wave(n)))
        after = await recv_until(robot, lambda m: m["type"] == "target")
        return served, refused, elapsed, after


def test_frames_beyond_the_rate_limit_are_refused_and_the_socket_stays_open(make_server):
    """The limiter (a token bucket, a tenth of a second of burst) at 200 frames/s, far below what the service
    handles even on a loaded machine: each frame is served or refused with a flood error naming its seq, never
    both, and the served ones are the burst plus what the rate refilled meanwhile, at most."""
    with make_server(max_frame_rate_hz=200.0) as live:
        served, refused, elapsed, after = run(_flood(live, 600))
    assert served | refused == set(range(600)) and not served & refused
    assert 20 <= len(served) <= 20 + 200 * elapsed + 1, (len(served), elapsed)
    assert after["seq"] == 600


def test_the_default_flood_limit_is_2000_frames_per_second(live_server):
    """At the default limit a back-to-back client is served at most the 200-frame burst plus 2,000 frames/s of
    the time its frames took (on a machine slower than that limit, as this one at load average 15, all are)."""
    assert live_server.service.settings.max_frame_rate_hz == 2000.0
    n = 3000
    served, refused, elapsed, after = run(_flood(live_server, n))
    assert served | refused == set(range(n)) and not served & refused
    assert min(n, 200) <= len(served) <= 200 + 2000 * elapsed + 1, (len(served), elapsed)
    assert after["seq"] == n


def test_a_message_over_1_mib_is_closed_by_the_websocket_layer_with_1009(live_server):
    async def scenario():
        async with websockets.connect(live_server.operator_url, max_size=None) as op:
            await recv_json(op)
            await op.send(json.dumps({"type": "frame", "seq": 1, "angles": NEUTRAL, "pad": "x" * (1 << 20)}))
            with pytest.raises(websockets.ConnectionClosed) as closed:
                await asyncio.wait_for(op.recv(), 10)
            return closed.value
    closed = run(scenario())
    assert closed.rcvd is not None and closed.rcvd.code == 1009
    # the server is up and the next operator drives
    async def again():
        async with websockets.connect(live_server.operator_url) as op:
            return (await recv_json(op))["type"]
    assert run(again()) == "welcome"


def test_ws_robot_refuses_a_client_without_the_token(make_server):
    with make_server(host="0.0.0.0", api_token="tok") as live:
        async def scenario():
            for url, headers in ((live.robot_url, None), (live.robot_url + "?token=wrong", None),
                                 (live.robot_url, {"Authorization": "Bearer wrong"})):
                with pytest.raises(websockets.InvalidStatus) as refused:
                    async with websockets.connect(url, additional_headers=headers):
                        pass
                assert refused.value.response.status_code == 403, url
            async with websockets.connect(live.robot_url + "?token=tok") as robot, \
                    websockets.connect(live.operator_url + "?token=tok") as op:
                await recv_json(op)
                await op.send(frame(0))
                return await recv_until(robot, lambda m: m["type"] == "target")

        assert run(scenario())["seq"] == 0


def _step_response(live) -> tuple[list[list[float]], np.ndarray]:
    """Hold NEUTRAL, then step to another pose and hold it: the q_raw of the targets after the step, in order (a
    frame another of its servo tick superseded has none)."""
    step = wave(300)

    async def scenario():
        async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
            await recv_json(op)
            for seq in range(20):
                await op.send(frame(seq, NEUTRAL))
                await asyncio.sleep(0.005)
            for seq in range(20, 60):
                await op.send(frame(seq, step))
                await asyncio.sleep(0.005)
            raws = {}
            while 59 not in raws:
                msg = await recv_json(robot, 5)
                if msg["type"] == "target" and msg["seq"] >= 20:
                    raws[msg["seq"]] = msg["q_raw"]
            return [raws[s] for s in sorted(raws)]

    return run(scenario()), TorchPipeline(load_bundle(DEFAULT_BUNDLE), double=True).batch(np.array([step]))[0]


def test_by_default_no_smoothing_and_no_deflate(live_server):
    raws, expected = _step_response(live_server)
    np.testing.assert_allclose(raws[0], expected, atol=1e-9)  # the model saw the frame as sent

    async def handshake():
        async with websockets.connect(live_server.robot_url, compression="deflate") as robot:
            return robot.response.headers.get("Sec-WebSocket-Extensions")

    assert run(handshake()) is None  # offered by the client, not taken by the server


def test_environment_settings_reach_the_service(tmp_path, monkeypatch):
    """`EMBODY_SMOOTHING=one_euro`, `EMBODY_WS_COMPRESSION=true` and `EMBODY_WATCHDOG_TIMEOUT` from the
    environment: the One Euro filter lags the step (the first target after it is not the model's output for
    the new pose, later ones converge on it), the sockets negotiate permessage-deflate, the watchdog waits."""
    monkeypatch.setenv("EMBODY_SMOOTHING", "one_euro")
    monkeypatch.setenv("EMBODY_WS_COMPRESSION", "true")
    monkeypatch.setenv("EMBODY_WATCHDOG_TIMEOUT", "0.5")
    settings = server_settings(tmp_path)
    assert (settings.smoothing, settings.ws_compression, settings.watchdog_timeout) == ("one_euro", True, 0.5)
    with run_server(settings) as live:
        raws, expected = _step_response(live)
        first, last = np.abs(np.array(raws[0]) - expected).max(), np.abs(np.array(raws[-1]) - expected).max()
        assert first > 1e-3, "the first frame after the step reached the model unfiltered"
        assert last < 0.5 * first  # the filter converges on the held pose

        async def handshake():
            async with websockets.connect(live.robot_url, compression="deflate") as robot:
                extensions = robot.response.headers.get("Sec-WebSocket-Extensions", "")
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
                await recv_json(op)
                await op.send(frame(0))
                sent = time.perf_counter()
                hold = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "watchdog_hold")
                return extensions, time.perf_counter() - sent, hold

        extensions, waited, _ = run(handshake())
        assert "permessage-deflate" in extensions
        assert 0.45 <= waited <= 1.0, waited  # 0.5 s, not the default 0.2 s
