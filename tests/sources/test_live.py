"""End to end against the real service (tests/live.py): replayed files and the Xsens bridge drive the robot.

A file the model has never seen the like of (CMU BVH: another person, another skeleton) must still reach the
robot smoothly and within limits: every target on /ws/robot inside the joint limits, and consecutive targets
within the safety filter's per-step velocity bound.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time

import numpy as np
import pytest

from app.sources.formats import read_motion_file
from app.sources.replay import replay
from app.sources.ws_client import OperatorClient, OperatorConnectError
from app.sources.xsens_bridge import XsensBridge
from app.sources.xsens_protocol import build_datagram, right_arm_items
from tests.sources.replay_timing import NEVER_SKIP_S
from tests.waiting import async_wait_until

pytestmark = pytest.mark.timeout(120)


async def _collect_targets(url: str, into: list[dict], ready: asyncio.Event) -> None:
    from websockets.asyncio.client import connect

    async with connect(url, proxy=None) as robot:
        ready.set()
        async for raw in robot:
            msg = json.loads(raw)
            if msg.get("type") == "target":
                into.append(msg)


async def _with_robot_subscriber(live, body):
    targets: list[dict] = []
    ready = asyncio.Event()
    sub = asyncio.create_task(_collect_targets(live.robot_url, targets, ready))
    await asyncio.wait_for(ready.wait(), 5)
    before = live.service.counters["targets"]
    try:
        result = await body()
        await async_wait_until(lambda: len(targets) >= live.service.counters["targets"] - before,
                               what="the last targets to reach the subscriber")
    finally:
        sub.cancel()
    return result, targets


def _assert_safe(live, targets: list[dict]) -> None:
    desc = live.service.description
    lo, hi = desc.limits()
    q = np.array([t["q"] for t in targets])  # (T, 7) rad
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9), "a target left the joint limits"
    # between two targets the servo loop ran `ticks` ticks of its fixed period: at most vmax per period each
    ticks = np.diff([t["tick"] for t in targets])[:, None]
    step_bound = np.asarray(desc.velocity_limits) * ticks / live.service.servo.ready.rate_hz
    steps = np.abs(np.diff(q, axis=0))
    assert np.all(steps <= step_bound + 1e-9), f"a target jumped: {(steps - step_bound).max(axis=0)} over the bound"


def _require_model(live) -> None:
    assert live.service.active is not None, "the shipped models/default.safetensors did not load"


def test_bvh_from_another_skeleton_drives_the_robot_smoothly_within_limits(live_server, shared_data):
    _require_model(live_server)
    track = read_motion_file(shared_data / "cmu_example.bvh")

    async def body():
        async with OperatorClient(live_server.operator_url, name="test bvh replay") as client:
            summary = await replay(track, client, loop=True, max_loops=2, max_lag_s=NEVER_SKIP_S)
        return summary, client.stats

    (summary, stats), targets = asyncio.run(_with_robot_subscriber(live_server, body))
    assert summary.sent == 2 * len(track) and summary.server_errors == 0, list(stats.errors)
    seqs = [t["seq"] for t in targets]
    assert sorted(seqs) == list(range(summary.sent))  # every frame sent reached the subscriber: 0 lost
    _assert_safe(live_server, targets)
    q = np.array([t["q"] for t in targets])
    assert np.ptp(q, axis=0).max() > 0.01  # the robot did follow the motion


def test_mvnx_replay_reaches_the_robot(live_server, shared_data):
    _require_model(live_server)
    track = read_motion_file(shared_data / "test_mocap.mvnx").from_time(1.0)

    async def body():
        async with OperatorClient(live_server.operator_url) as client:
            return await replay(track, client, rate=2.0, max_lag_s=NEVER_SKIP_S)

    summary, targets = asyncio.run(_with_robot_subscriber(live_server, body))
    assert summary.sent == len(track) and summary.server_errors == 0
    assert sorted(t["seq"] for t in targets) == list(range(summary.sent))  # every target reached us: 0 lost
    _assert_safe(live_server, targets)


def _udp_send(port: int, datagrams: list[bytes], gap_s: float) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))
            time.sleep(gap_s)


def test_xsens_bridge_frames_reach_the_service(live_server, shared_data):
    """Real MVN angles (the MVNX export), streamed as MXTP20 datagrams over loopback UDP, some split in two."""
    track = read_motion_file(shared_data / "test_mocap.mvnx")
    datagrams = []
    for k, a in enumerate(track.angles[:60]):
        items = [(256 * 1, 256 * 2, 0.5, 0.5, 0.5)] + right_arm_items(a)
        if k % 3 == 0:
            datagrams += [build_datagram(k, items[:3], time_code_ms=17 * k, datagram_index=0, last=False),
                          build_datagram(k, items[3:], time_code_ms=17 * k, datagram_index=1, last=True)]
        else:
            datagrams.append(build_datagram(k, items, time_code_ms=17 * k))
        datagrams.append(build_datagram(k, items, message_type=2))  # pose datagrams MVN also sends
    frames_before = live_server.service.counters["frames"]

    async def body():
        async with OperatorClient(live_server.operator_url, name="xsens bridge") as client:
            bridge = XsensBridge(client, udp_port=0)
            await bridge.start()
            await asyncio.to_thread(_udp_send, bridge.port, datagrams, 1 / 240)
            await async_wait_until(lambda: live_server.service.counters["frames"] - frames_before >= 60,
                                   what="the bridge's 60 frames at the service")
            await bridge.stop()
            return bridge, client.stats

    (bridge, stats), targets = asyncio.run(_with_robot_subscriber(live_server, body))
    assert bridge.stats.frames_sent == 60 and bridge.assembler.counters.other_types == 60
    assert live_server.service.counters["frames"] - frames_before == 60
    assert stats.server_errors == 0, list(stats.errors)
    assert len(targets) == 60  # one target per frame forwarded: 0 lost
    _assert_safe(live_server, targets)


def test_token_is_required_beyond_loopback_and_accepted(make_server):
    with make_server(api_token="tok-123") as live:
        async def send(token):
            async with OperatorClient(live.operator_url, token=token) as client:
                frames = live.service.counters["frames"]
                ok = await client.send_frame(0, 0.0, [0.0] * 12)
                await async_wait_until(lambda: live.service.counters["frames"] > frames, what="the frame served")
                return ok

        with pytest.raises(OperatorConnectError, match="HTTP 403|code 1008"):
            asyncio.run(send("wrong"))
        before = live.service.counters["frames"]
        assert asyncio.run(send("tok-123")) is True
        assert live.service.counters["frames"] == before + 1


def test_second_source_is_refused_unless_it_takes_over(live_server):
    async def scenario():
        first = OperatorClient(live_server.operator_url, name="first")
        await first.connect()
        with pytest.raises(OperatorConnectError, match="not accepted as the operator.*--takeover"):
            await OperatorClient(live_server.operator_url, name="second").connect()
        second = OperatorClient(live_server.operator_url, name="second", takeover=True)
        await second.connect()
        await async_wait_until(lambda: first.stats.taken_over, what="the first source told it was taken over")
        sent_after = await first.send_frame(1, 0.0, [0.0] * 12)
        await first.close()
        ok = await second.send_frame(2, 0.0, [0.0] * 12)
        await second.close()
        return first.stats, sent_after, ok

    stats, sent_after, ok = asyncio.run(scenario())
    assert stats.taken_over and not sent_after and ok
    assert stats.reconnects == 0  # a source that was taken over does not fight back
