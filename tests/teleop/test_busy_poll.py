"""`--busy-poll`: the loop spins only while frames stream, and everything the socket contract promises still holds."""

from __future__ import annotations

import asyncio
import time

import httpx
import pytest
import websockets

from app.core.cpus import usable_cpus
from app.teleop.busy_poll import MIN_CPUS_TO_SPIN_BESIDE_LOAD, BusyPoller
from tests.teleop.helpers import frame, recv_json, recv_until, wave


def test_the_poller_spins_while_frames_are_recent_and_blocks_after_the_hold():
    async def scenario() -> tuple[int, int, int, bool]:
        last: list[float | None] = [None]
        poller = BusyPoller(lambda: last[0], hold_s=0.2)
        task = asyncio.create_task(poller.run())
        await asyncio.sleep(0.1)
        idle = poller.spins  # no frame yet
        last[0] = time.perf_counter()
        await asyncio.sleep(0.1)
        streaming = poller.spins - idle
        spinning_then = poller.spinning
        await asyncio.sleep(0.25)  # past the hold
        settled = poller.spins
        await asyncio.sleep(0.1)
        task.cancel()
        return idle, streaming, poller.spins - settled, spinning_then and not poller.spinning

    idle, streaming, after, switched = asyncio.run(scenario())
    assert idle == 0 and after == 0
    assert streaming >= 1000  # thousands of loop iterations in 0.1 s: the loop never blocked
    assert switched


def test_the_poller_does_not_spin_while_paused_and_spins_again_after():
    async def scenario() -> tuple[int, bool, int, bool]:
        last: list[float | None] = [None]
        pause = [True]
        poller = BusyPoller(lambda: last[0], hold_s=5.0, pause=lambda: pause[0])
        task = asyncio.create_task(poller.run())
        last[0] = time.perf_counter()
        await asyncio.sleep(0.1)
        paused_spins, paused = poller.spins, poller.paused and not poller.spinning
        pause[0] = False
        await asyncio.sleep(0.1)
        resumed = poller.spins - paused_spins
        spinning = poller.spinning and not poller.paused
        task.cancel()
        return paused_spins, paused, resumed, spinning

    paused_spins, paused, resumed, spinning = asyncio.run(scenario())
    assert paused_spins == 0 and paused  # frames recent, but held off: the loop blocked
    assert resumed >= 1000 and spinning


def test_the_spin_rehearses_at_its_period_and_only_while_spinning():
    async def scenario() -> tuple[list[float], int]:
        last: list[float | None] = [None]
        calls: list[float] = []

        def rehearse() -> bool:
            calls.append(time.perf_counter())
            return True

        poller = BusyPoller(lambda: last[0], hold_s=0.2, rehearse=rehearse, rehearse_every_s=0.002)
        task = asyncio.create_task(poller.run())
        await asyncio.sleep(0.05)
        idle = len(calls)  # no frame yet: not spinning, no rehearsal
        last[0] = time.perf_counter()
        await asyncio.sleep(0.3)  # 0.2 s of spinning, then past the hold
        spun = calls[idle:]
        settled = len(calls)
        await asyncio.sleep(0.1)
        task.cancel()
        assert idle == 0 and poller.rehearsals == len(calls)
        return spun, len(calls) - settled, last[0]

    spun, after, last = asyncio.run(scenario())
    assert after == 0  # none once the hold passed
    assert spun[-1] - last < 0.2 + 0.05  # the hold, and the batch of loop iterations it ends in
    assert len(spun) >= 40  # 0.2 s at one per 2 ms: about 100
    gaps = [b - a for a, b in zip(spun, spun[1:], strict=False)]
    assert min(gaps) >= 0.002  # never more often than the period


def test_without_rehearse_the_spin_rehearses_nothing():
    async def scenario() -> int:
        poller = BusyPoller(lambda: time.perf_counter(), hold_s=0.2)
        task = asyncio.create_task(poller.run())
        await asyncio.sleep(0.05)
        task.cancel()
        return poller.rehearsals

    assert asyncio.run(scenario()) == 0


def test_a_busy_polling_server_serves_frames_holds_on_the_watchdog_and_reports_it(make_server):
    with make_server(busy_poll=True) as live:
        assert httpx.get(f"{live.http_url}/api/health").json()["busy_poll"] == {
            "spinning": False, "rehearsals": 0, "paused": False}

        async def scenario():
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
                await recv_json(op)
                for seq in range(20):
                    await op.send(frame(seq, wave(seq)))
                    last_sent = time.time()  # the event's `t` is the server's time.time() at the hold
                    await asyncio.sleep(0.005)
                targets = []
                while len(targets) < 20:
                    msg = await recv_json(robot)
                    if msg["type"] == "target":
                        targets.append(msg["seq"])
                spinning = (await asyncio.to_thread(httpx.get, f"{live.http_url}/api/health")).json()["busy_poll"]
                hold = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "watchdog_hold")
                return targets, spinning, hold["t"] - last_sent

        targets, spinning, hold_after = asyncio.run(asyncio.wait_for(scenario(), 60))
        assert targets == list(range(20)) and spinning["spinning"] is True
        assert spinning["rehearsals"] > 20  # the spin rehearses every 0.5 ms: more often than frames came (5 ms)
        assert 0.1 <= hold_after <= 0.35  # the watchdog task still runs on a spinning loop (0.2 s after the last frame)
        time.sleep(1.3)  # past the one-second hold: the loop blocks again
        after = httpx.get(f"{live.http_url}/api/health").json()["busy_poll"]
        assert after["spinning"] is False and live.service.busy_poller.spins > 0
        assert live.service.prewarmer.rehearsals <= 2  # it stood by while the poller rehearsed


def test_serve_has_the_flag_and_the_setting_defaults_off():
    from app.core.config import Settings

    assert Settings().busy_poll is False
    import argparse

    from app.commands import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    assert parser.parse_args(["serve", "--busy-poll"]).busy_poll is True
    assert parser.parse_args(["serve"]).busy_poll is None  # the setting (or EMBODY_BUSY_POLL) decides


@pytest.mark.skipif(usable_cpus() >= MIN_CPUS_TO_SPIN_BESIDE_LOAD, reason="the pause is for machines of 1-2 CPUs")
def test_on_two_cpus_the_spin_pauses_while_a_retrain_runs_and_frames_still_flow(make_server):
    with make_server(busy_poll=True) as live:
        service = live.service

        async def stream(op, robot, first: int, n: int) -> list[int]:
            seqs = []
            for seq in range(first, first + n):
                await op.send(frame(seq, wave(seq)))
                await asyncio.sleep(0.005)
            while len(seqs) < n:
                msg = await recv_json(robot)
                if msg["type"] == "target":
                    seqs.append(msg["seq"])
            return seqs

        async def scenario():
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
                await recv_json(op)
                before = await stream(op, robot, 0, 20)
                spun = service.busy_poller.spinning
                job = await asyncio.to_thread(service.training.start, {
                    "kind": "mapper", "base_bundle": str(service.active.path), "recordings": [],
                    "include_base_pairs": True, "steps": 200_000, "seed": 0})
                during = await stream(op, robot, 20, 40)
                health = (await asyncio.to_thread(httpx.get, f"{live.http_url}/api/health")).json()["busy_poll"]
                spins = service.busy_poller.spins
                more = await stream(op, robot, 60, 20)
                held = service.busy_poller.spins == spins
                await asyncio.to_thread(service.training.cancel, job.id)
                return before, spun, during + more, health, held

        before, spun, during, health, held = asyncio.run(asyncio.wait_for(scenario(), 120))
        assert before == list(range(20)) and spun  # streaming, no retrain: it spins
        assert during == list(range(20, 80))  # every frame served while it holds the spin off
        assert health["paused"] is True and health["spinning"] is False and held


@pytest.mark.skipif(usable_cpus() >= MIN_CPUS_TO_SPIN_BESIDE_LOAD, reason="the pause is for machines of 1-2 CPUs")
def test_on_two_cpus_the_spin_pauses_while_a_browser_on_this_machine_has_the_scene_open(make_server):
    with make_server(busy_poll=True) as live:
        service = live.service

        async def scenario() -> list[tuple[bool, bool]]:
            seen = []
            async with websockets.connect(live.robot_url), websockets.connect(live.operator_url) as op:
                await recv_json(op)
                # the scene's reports as the console host stores them: none, a local browser, a remote one only
                for stats in (None, {"browsers": 1, "local_browsers": 1}, {"browsers": 1, "local_browsers": 0}):
                    service.scene_stats = stats
                    for seq in range(len(seen) * 20, len(seen) * 20 + 20):
                        await op.send(frame(seq, wave(seq)))
                        await asyncio.sleep(0.005)
                    seen.append((service.busy_poller.spinning, service.busy_poller.paused))
            return seen

        seen = asyncio.run(asyncio.wait_for(scenario(), 60))
        assert seen == [(True, False), (False, True), (True, False)]
