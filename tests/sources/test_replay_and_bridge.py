"""Replay and the Xsens bridge against a small operator-socket server: what arrives, when, and what is counted."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import pytest

from app.sources.replay import replay
from app.sources.track import MotionTrack
from app.sources.ws_client import OperatorClient, OperatorConnectError
from app.sources.xsens_bridge import XsensBridge
from app.sources.xsens_protocol import build_datagram, right_arm_items
from tests.sources.replay_timing import NEVER_SKIP_S
from tests.waiting import async_wait_until


def _track(n: int = 30, rate: float = 100.0) -> MotionTrack:
    t = np.arange(n) / rate
    k = np.arange(n)[:, None]
    return MotionTrack(t, 10 * np.sin(0.2 * k + np.arange(12)), rate, "test track")


def test_replay_sends_every_frame_on_the_file_timestamps(operator_server):
    # Uneven steps, 5 and 25 ms by turns: a replay on a nominal rate would be 10 ms off on every step.
    t = np.concatenate([[0.0], np.cumsum(np.tile([0.005, 0.025], 15))])
    base = _track(n=t.size)
    track = MotionTrack(t, base.angles, 66.7, "uneven")

    async def go():
        async with OperatorClient(operator_server.url, name="test replay") as client:
            return await replay(track, client)

    summary = asyncio.run(go())
    assert summary.sent == len(track) and summary.server_errors == 0
    frames = operator_server.frames
    assert [f["seq"] for _, f in frames] == list(range(len(track)))
    np.testing.assert_allclose([f["angles"] for _, f in frames], track.angles)
    np.testing.assert_allclose([f["t"] for _, f in frames], t, atol=1e-9)  # the file's clock, rate 1
    arrival = np.array([a for a, _ in frames])
    # Each step waits for its own timestamp: the 25 ms steps arrive about 20 ms later than the 5 ms ones (a
    # replay on a nominal rate would space them alike). How close to the timestamps it sends is a benchmark's
    # figure (bench/bench_sources.py, replay: send and arrival error), not this test's.
    gaps = np.diff(arrival)
    assert np.median(gaps[1::2]) - np.median(gaps[0::2]) > 0.010, gaps
    span_error = (arrival[-1] - arrival[0]) - (t[-1] - t[0])
    assert abs(span_error) < 0.03  # drift-free: the last frame is due at its own timestamp
    assert len(summary.timing_errors_s) == len(track)  # the summary times every send
    assert operator_server.hellos[0]["name"] == "test replay"


def test_replay_rate_and_loop(operator_server):
    track = _track(n=10, rate=50.0)  # 0.18 s per pass at rate 1

    async def go():
        async with OperatorClient(operator_server.url) as client:
            return await replay(track, client, rate=2.0, loop=True, max_loops=3)

    summary = asyncio.run(go())
    elapsed = summary.duration_s
    assert summary.sent == 30 and summary.loops == 3
    period = (0.18 + 0.02) / 2.0  # the last frame to the first of the next pass is one step
    # Never early; late only by the machine's load, and far from the 0.58 s the same loops take at rate 1.
    assert 2 * period + 0.09 - 0.003 <= elapsed < 0.45
    ts = [f["t"] for _, f in operator_server.frames]
    assert np.all(np.diff(ts) > 0)  # the frame clock keeps rising across loops
    assert [f["seq"] for _, f in operator_server.frames] == list(range(30))


def test_frames_outside_the_contract_are_refused_before_sending(operator_server):
    track = _track(n=6)
    angles = track.angles.copy()
    angles[2, 8] = 400.0  # elbow flexion beyond any human
    angles[4, 0] = np.nan
    bad = MotionTrack(track.t, angles, track.rate_hz, "bad")

    async def go():
        async with OperatorClient(operator_server.url) as client:
            s = await replay(bad, client, max_lag_s=NEVER_SKIP_S)
            return s, client.stats

    summary, stats = asyncio.run(go())
    assert summary.sent == 4 and summary.refused_locally == 2
    assert [seq for seq, _ in stats.refusals] == [2, 4]
    assert "jRightElbow_z=400.0" in stats.refusals[0][1] and "not finite" in stats.refusals[1][1]
    assert [f["seq"] for _, f in operator_server.frames] == [0, 1, 3, 5]


def test_server_errors_are_collected_in_the_summary(operator_server):
    track = _track(n=8)
    angles = track.angles.copy()
    angles[[1, 5], 0] = 55.0  # the test server answers an error for a girdle angle above 50

    async def go():
        async with OperatorClient(operator_server.url) as client:
            s = await replay(MotionTrack(track.t, angles, 100.0, "x"), client, max_lag_s=NEVER_SKIP_S)
            return s, client.stats

    summary, stats = asyncio.run(go())
    assert summary.sent == 8 and summary.server_errors == 2
    assert [e.seq for e in stats.errors] == [1, 5] and stats.errors[0].detail == "test: girdle too high"
    assert any("errors the server returned: 2" in line for line in summary.lines(stats))


def test_client_reconnects_after_the_server_drops_it(operator_server):
    track = _track(n=60, rate=100.0)

    async def go():
        async with OperatorClient(operator_server.url) as client:
            task = asyncio.create_task(replay(track, client, max_lag_s=NEVER_SKIP_S))
            await asyncio.sleep(0.2)
            await asyncio.to_thread(operator_server.drop_connections)
            s = await task
            return s, client.stats

    summary, stats = asyncio.run(go())
    assert stats.reconnects == 1 and operator_server.connections == 2
    assert summary.sent + stats.dropped_disconnected == 60
    assert summary.sent >= 40  # a short gap, not the rest of the file
    seqs = [f["seq"] for _, f in operator_server.frames]
    assert seqs == sorted(seqs) and seqs[-1] == 59


def test_token_goes_in_the_authorization_header(operator_server):
    operator_server.token = "s3cret"

    async def go(token):
        async with OperatorClient(operator_server.url, token=token) as client:
            return await client.send_frame(0, 0.0, [0.0] * 12)

    with pytest.raises(OperatorConnectError, match="closed the connection \\(code 1008: missing or wrong API token"):
        asyncio.run(go(None))
    assert asyncio.run(go("s3cret")) is True


def test_connection_refused_is_a_clear_error():
    with socket.socket() as s:  # bound and never listening: the port stays ours and refuses connections
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(OperatorConnectError, match=f"127.0.0.1:{port}.*cannot connect"):
            asyncio.run(OperatorClient(f"ws://127.0.0.1:{port}/ws/operator").connect())


def _send_udp(port: int, datagrams: list[bytes], gap_s: float = 0.002) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))
            time.sleep(gap_s)


def test_bridge_forwards_udp_joint_angles_as_frames(operator_server):
    rng = np.random.default_rng(0)
    samples = rng.uniform(-20, 20, (20, 12))
    datagrams = []
    for k, a in enumerate(samples):
        items = [(256 * 1, 256 * 2, 1.0, 2.0, 3.0)] + right_arm_items(a)
        if k % 2:  # every other sample split in two datagrams
            datagrams += [build_datagram(k, items[:2], time_code_ms=10 * k, datagram_index=0, last=False),
                          build_datagram(k, items[2:], time_code_ms=10 * k, datagram_index=1, last=True)]
        else:
            datagrams.append(build_datagram(k, items, time_code_ms=10 * k))
        if k == 5:
            datagrams += [build_datagram(k, items, message_type=2), build_datagram(k, items, character_id=3),
                          datagrams[-1][:30]]

    async def go():
        async with OperatorClient(operator_server.url, name="xsens bridge") as client:
            bridge = XsensBridge(client, udp_port=0)
            await bridge.start()
            await asyncio.to_thread(_send_udp, bridge.port, datagrams)
            await async_wait_until(lambda: len(operator_server.frames) >= 20, what="the 20 frames at the server")
            await bridge.stop()
            return bridge

    bridge = asyncio.run(go())
    got = np.array([f["angles"] for _, f in operator_server.frames])
    np.testing.assert_allclose(got, samples, atol=1e-4)  # float32 on the wire
    np.testing.assert_allclose([f["t"] for _, f in operator_server.frames], np.arange(20) / 100)
    c = bridge.assembler.counters
    assert (c.other_types, c.other_characters, c.truncated) == (1, 1, 1)
    assert bridge.stats.frames_sent == 20
    med, p99 = bridge.stats.latency()
    assert 0 < med <= p99  # measured for every frame forwarded; how fast: bench/bench_sources.py (Xsens bridge)


def test_frames_made_late_by_a_stall_are_skipped_not_sent_in_a_burst(operator_server):
    track = _track(n=40, rate=100.0)

    async def stall():
        await asyncio.sleep(0.1)
        time.sleep(0.15)  # the event loop is blocked: frames due meanwhile become late

    async def go():
        async with OperatorClient(operator_server.url) as client:
            staller = asyncio.create_task(stall())
            s = await replay(track, client, max_lag_s=0.05)
            await staller
            return s

    summary = asyncio.run(go())
    assert summary.sent + summary.skipped_late == 40
    assert summary.skipped_late >= 5  # ~15 frames fell due during the stall; all but the last 50 ms are dropped
    # What was sent went out within the allowed lag of its due time: no backlog sent late in a burst.
    assert summary.timing_errors_s.max() < 0.05 + 0.02
