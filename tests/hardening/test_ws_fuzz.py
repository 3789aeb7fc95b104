"""10,000 malformed, huge, binary, partial and interleaved messages on /ws/operator, a subscriber watching."""

from __future__ import annotations

import asyncio
import json
import random

import numpy as np
import pytest
import websockets

from tests.teleop.helpers import NEUTRAL, wave
from tests.waiting import async_wait_until


def _rss_mb(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 1e6


def _bad_message(rng: random.Random, seq: int) -> str | bytes:
    good = json.dumps({"type": "frame", "seq": seq, "angles": wave(seq)})
    kind = rng.randrange(12)
    if kind == 0:
        return good[: rng.randrange(1, len(good) - 1)]  # partial
    if kind == 1:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))  # binary
    if kind == 2:
        return json.dumps({"type": "frame", "seq": seq, "angles": NEUTRAL, "pad": "x" * rng.randrange(5000, 60000)})
    if kind == 3:
        return json.dumps({"type": "frame", "seq": seq, "angles": [rng.uniform(-1e9, 1e9) for _ in range(12)]})
    if kind == 4:
        return json.dumps({"type": "frame", "seq": seq, "angles": NEUTRAL[: rng.randrange(0, 12)]})
    if kind == 5:
        return '{"type": "frame", "seq": ' + str(seq) + ', "angles": [' + ",".join(["NaN"] * 12) + "]}"
    if kind == 6:
        return json.dumps({"type": "frame", "seq": seq, "angles": ["1"] * 12})
    if kind == 7:
        return json.dumps([[[[[[seq]]]]]])
    if kind == 8:
        return json.dumps({"type": rng.choice(["", "frames", None, 5, "target"]), "seq": seq})
    if kind == 9:
        return "[" * rng.randrange(1, 3000)  # deep nesting
    if kind == 10:
        return json.dumps({"type": "frame", "seq": -seq - 1, "angles": NEUTRAL})
    return json.dumps({"type": "frame", "seq": "x" * 10, "angles": {"a": 1}})


@pytest.mark.slow
def test_fuzzer_never_breaks_the_server_or_the_limits(make_server):
    rng = random.Random(42)
    n_total = 10_000
    with make_server(max_frame_rate_hz=1_000_000, watchdog_timeout=5.0) as live:
        service = live.service
        targets: list[tuple[int, np.ndarray]] = []
        service.taps.add(lambda topic, msg: targets.append((msg["tick"], np.array(msg["q"])))
                            if topic == "/robot/target" else None)
        servo_pid = service.servo.process.pid

        async def scenario():
            async with websockets.connect(live.robot_url, max_queue=None) as robot, \
                    websockets.connect(live.operator_url, max_size=None) as op:
                await op.recv()  # welcome
                seen = {"targets": 0, "frames": 0}

                async def watch():
                    async for text in robot:
                        if '"target"' in text:
                            msg = json.loads(text)
                            seen["targets"] += 1
                            seen["frames"] += 1 + len(msg.get("superseded") or ())

                watcher = asyncio.create_task(watch())
                errors = 0
                bad = 0
                good = 0
                rss_start = None
                for i in range(n_total):
                    if rng.random() < 0.3:
                        await op.send(json.dumps({"type": "frame", "seq": i, "angles": wave(i)}))
                        good += 1
                    else:
                        await op.send(_bad_message(rng, i))
                        bad += 1
                    if i % 50 == 49:  # read the answers so far
                        while True:
                            try:
                                msg = json.loads(await asyncio.wait_for(op.recv(), 0.5 if i % 1000 == 999 else 0.01))
                            except TimeoutError:
                                break
                            errors += msg["type"] == "error"
                    if i == 1000:
                        rss_start = _rss_mb(), _rss_mb(servo_pid)
                while True:
                    try:
                        msg = json.loads(await asyncio.wait_for(op.recv(), 1.0))
                    except TimeoutError:
                        break
                    errors += msg["type"] == "error"
                await async_wait_until(lambda: seen["targets"] >= service.counters["targets"],
                                       what="every target published to the watcher")
                watcher.cancel()
                return errors, bad, good, seen["frames"], rss_start, (_rss_mb(), _rss_mb(servo_pid))

        errors, bad, good, seen_frames, rss_start, rss_end = asyncio.run(scenario())
        assert errors == bad, f"{bad} bad messages, {errors} errors answered"
        assert seen_frames == good  # every good frame mapped, or superseded by a newer one of its tick
        health = service.counters
        assert health["frames"] == good
        lo, hi = service.description.limits()
        margin = service.settings.position_margin
        vmax = np.array(service.description.velocity_limits)
        qs = np.array([q for _, q in targets])
        ticks = np.array([t for t, _ in targets])
        assert np.all(qs >= lo + margin - 1e-9) and np.all(qs <= hi - margin + 1e-9)
        dt = np.diff(ticks) / service.servo.ready.rate_hz  # the servo loop's periods between two targets
        assert np.all(np.abs(np.diff(qs, axis=0)) <= vmax * dt[:, None] + 1e-9)
        for where, start, end in zip(("web process", "servo loop"), rss_start, rss_end, strict=True):
            assert end - start < 40, f"the {where}'s memory grew {end - start:.1f} MB"
