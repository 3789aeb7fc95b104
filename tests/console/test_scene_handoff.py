"""Browsers' scene sockets on the app's port are handed to the scene's process (app/api/socket_handoff.py,
app/api/routes/scene_proxy.py, app/console/socket_splice.py): each gets the whole scene from there, the service
counts it, and where the handoff is off or the scene cannot take a socket, the socket is relayed here instead."""

from __future__ import annotations

import asyncio
import os
import time

import httpx
import pytest

from tests.console.scene_clients import _one
from tests.live import run_server, server_settings
from tests.recording.bundles import ensure_bundle

pytestmark = pytest.mark.timeout(240)


def _health(live) -> dict:
    return httpx.get(live.http_url + "/api/health").json()


def _wait(live, cond, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        health = _health(live)
        if cond(health):
            return health
        time.sleep(0.2)
    raise AssertionError(f"not reached in {timeout} s: {_health(live)}")


def _scenes(live, n: int) -> list[tuple[int, bool]]:
    """`n` scene clients at once through the app's port, each read until its whole scene arrived."""
    url = live.http_url.replace("http", "ws") + "/scene"

    async def clients() -> list[tuple[int, bool]]:
        return await asyncio.wait_for(asyncio.gather(*(_one(url) for _ in range(n))), 60)

    return asyncio.run(clients())


@pytest.fixture
def console(tmp_path, request):
    ensure_bundle(tmp_path / "models")
    overrides = getattr(request, "param", {})
    with run_server(server_settings(tmp_path, viser=True, viser_port=0, **overrides)) as live:
        _wait(live, lambda h: h.get("scene_path"))
        yield live


def test_scene_sockets_go_to_the_scenes_process_whole(console):
    got = _scenes(console, 3)
    assert all(done for _, done in got) and min(n for n, _ in got) >= 200_000, got
    health = _health(console)
    assert health["scene_sockets"] == {"handed_off": 3, "proxied": 0}
    assert getattr(console.app.state, "scene_relay", None) is None  # no socket of the scene's ran through here


def test_the_scene_counts_the_browsers_it_serves(console):
    url = console.http_url.replace("http", "ws") + "/scene"
    from websockets.asyncio.client import connect

    from bench.scene_readers import SUBPROTOCOL

    def seen(h: dict) -> tuple[int, int]:
        return h["scene"]["browsers"], h["scene"]["local_browsers"]

    async def scenario() -> tuple[tuple[int, int], tuple[int, int]]:
        async with connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as a, \
                connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as b:
            assert a.subprotocol == b.subprotocol == SUBPROTOCOL  # Viser's own answer to the handshake
            await a.recv()
            await b.recv()
            during = await asyncio.to_thread(_wait, console, lambda h: (h["scene"] or {}).get("browsers") == 2, 10)
        after = await asyncio.to_thread(_wait, console, lambda h: (h["scene"] or {}).get("browsers") == 0, 10)
        return seen(during), seen(after)

    assert asyncio.run(scenario()) == ((2, 2), (0, 0))  # both from loopback: browsers on this machine


@pytest.mark.parametrize("console", [{"scene_handoff": False}], indirect=True)
def test_with_the_handoff_off_the_scene_is_relayed_through_the_service(console):
    got = _scenes(console, 2)
    assert all(done for _, done in got), got
    assert _health(console)["scene_sockets"] == {"handed_off": 0, "proxied": 2}


def test_a_socket_the_scene_cannot_take_is_relayed_instead(console):
    service = console.app.state.service
    offered: list[bytes] = []

    def refuse(fd: int, request: bytes) -> bool:
        offered.append(request)
        return False

    service.scene_handoff = refuse
    got = _scenes(console, 1)
    assert got[0][1], got
    assert _health(console)["scene_sockets"] == {"handed_off": 0, "proxied": 1}
    # what the scene would have been given: the browser's upgrade, for Viser's root path, without the query
    assert offered[0].startswith(b"GET / HTTP/1.1\r\n") and offered[0].endswith(b"\r\n\r\n")
    assert b"sec-websocket-key: " in offered[0].lower()


TOKEN = "s3cret-scene"


@pytest.mark.parametrize("console", [{"api_token": TOKEN}], indirect=True)
def test_with_a_token_the_scene_socket_is_handed_off_only_with_the_token(console):
    import websockets
    from websockets.asyncio.client import connect

    from bench.scene_readers import SUBPROTOCOL, replay_done

    url = console.http_url.replace("http", "ws") + "/scene"

    async def whole(target: str, **kwargs) -> bool:
        async with connect(target, subprotocols=[SUBPROTOCOL], max_size=None, **kwargs) as ws:
            while True:
                message = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(message, bytes) and replay_done(message):
                    return True

    async def scenario() -> list[int]:
        refused = []
        for target in (url, url + "/?token=wrong"):
            with pytest.raises(websockets.InvalidStatus) as caught:
                await whole(target)
            refused.append(caught.value.response.status_code)
        assert await whole(url + f"?token={TOKEN}")
        assert await whole(url + "/", additional_headers={"Authorization": f"Bearer {TOKEN}"})
        assert await whole(url, additional_headers={"Cookie": f"embody_token={TOKEN}"})
        return refused

    assert asyncio.run(scenario()) == [401, 401]
    assert _health(console)["scene_sockets"] == {"handed_off": 3, "proxied": 0}


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux's")
def test_the_scenes_process_runs_every_thread_at_batch_policy_and_a_lower_priority(console):
    from app.console.scene_process import SCENE_NICE

    pid = console.app.state.console.process.pid
    threads = [int(tid) for tid in os.listdir(f"/proc/{pid}/task")]
    assert len(threads) > 2  # Viser's server, the renders, the splicer, the stats: each inherits the policy
    assert {tid: os.sched_getscheduler(tid) for tid in threads} == dict.fromkeys(threads, os.SCHED_BATCH)
    own = os.getpriority(os.PRIO_PROCESS, 0)
    assert {os.getpriority(os.PRIO_PROCESS, tid) for tid in threads} == {min(own + SCENE_NICE, 19)}
