"""The collision guard on a live service: random and edge-of-range operator motion never yields a target in
contact, a bad scene file or threshold order is one clear error, collision reports reach the target and are
events at most twice a second. The `/api/scene` route's tests are in tests/api/routes/test_scene.py."""

from __future__ import annotations

import asyncio
import json
import math
import time

import numpy as np
import pytest
import websockets

from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG
from app.robots.kinematics import Kinematics
from tests.live import server_settings
from tests.robots.collision_oracle import CoalOracle
from tests.teleop.helpers import recv_json, send_paced
from tests.waiting import async_wait_until


def _operator_angles(rng: np.random.Generator, n: int) -> list[list[float]]:
    """Smooth random motion across the operator's plausible ranges, and poses at their edges."""
    lo, hi = PLAUSIBLE_LOW_DEG, PLAUSIBLE_HIGH_DEG
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    phase, freq = rng.uniform(0, 2 * math.pi, 12), rng.uniform(0.5, 3.0, 12)
    out = []
    corner = rng.integers(0, 2, 12)
    for i in range(n):
        t = i / 100.0
        if (i // 50) % 2:  # edges: every angle at one end of its range, switching every half second
            if i % 50 == 0:
                corner = rng.integers(0, 2, 12)
            out.append((np.where(corner, hi, lo)).tolist())
        else:
            out.append((mid + half * np.sin(freq * t + phase)).tolist())
    return out


def test_random_and_edge_of_range_operator_motion_never_yields_a_target_in_contact(make_server):
    """Through the live service; tests/servo/test_loop_safety.py checks every tick's command the same way."""
    rng = np.random.default_rng(12)
    frames = _operator_angles(rng, 1500)
    with make_server(max_frame_rate_hz=1_000_000, watchdog_timeout=5.0, control_rate_hz=1000) as live:
        service = live.service
        targets: list[np.ndarray] = []
        service.taps.add(lambda topic, msg: targets.append(np.array(msg["q"])) if topic == "/robot/target"
                            else None)

        async def scenario():
            async with websockets.connect(live.operator_url) as op:
                await recv_json(op)  # welcome
                await send_paced(op, [json.dumps({"type": "frame", "seq": i, "angles": angles})
                                      for i, angles in enumerate(frames)], 500.0)
                await async_wait_until(lambda: service.counters["frames"] >= len(frames),
                                       what="every frame answered")

        asyncio.run(scenario())
        assert len(targets) > 1000
        oracle = CoalOracle(service.description.collision, Kinematics(service.description), service.scene)
        worst = min(oracle.min_distance(q) for q in targets)
        assert worst > 0.0
        steps = [(a, b) for a, b in zip(targets, targets[1:], strict=False) if not np.array_equal(a, b)]
        for a, b in steps[:: max(1, len(steps) // 200)]:
            for s in np.linspace(0.0, 1.0, 9)[1:-1]:
                assert oracle.min_distance(a + s * (b - a)) > 0.0


def test_a_bad_scene_file_or_threshold_order_is_one_clear_error(tmp_path):
    from pydantic import ValidationError

    from app.core.config import Settings
    from app.robots.workcell import SceneFileError
    from app.teleop.build import build_service

    bad = tmp_path / "cell.json"
    bad.write_text('{"objects": [{"name": "x", "shape": "cone"}]}')
    with pytest.raises(SceneFileError, match="cell.json: not a valid scene: objects.0"):
        build_service(server_settings(tmp_path, scene=bad))
    with pytest.raises(ValidationError, match="must be below singularity_stop"):
        Settings(singularity_slowdown=40.0)


def test_collision_reports_reach_the_target_and_are_events_at_most_twice_a_second(make_server):
    from app.servo.loop import GUARD_EVENT_INTERVAL

    into_table = np.radians([0.0, 130.0, 0.0, -20.0, 0.0, 0.0, 0.0])
    with make_server() as live:
        service = live.service

        async def run() -> tuple[float, list[dict], list[dict]]:
            # A demonstration-like stream into the table: the soft start and the speed limits take a few seconds
            # to bring the arm there, so stream until the guard first reports (at most 10 s), then 1.5 s more.
            messages, events = [], []
            async with websockets.connect(live.robot_url) as robot:
                async def read() -> None:
                    async for text in robot:
                        msg = json.loads(text)
                        (messages if msg["type"] == "target" else events).append(msg)

                reader = asyncio.create_task(read())
                start = time.perf_counter()
                first_report: float | None = None
                while (now := time.perf_counter()) - start < 10.0 and \
                        (first_report is None or now - first_report < 1.5):
                    service.command_direct(into_table)
                    if first_report is None and any(w.startswith("collision_") for m in messages[-5:]
                                                    for w in m["safety"]):
                        first_report = now
                    await asyncio.sleep(0.004)
                elapsed = time.perf_counter() - start
                await asyncio.sleep(0.1)
                reader.cancel()
            return elapsed, messages, events

        elapsed, messages, events = asyncio.run(asyncio.wait_for(run(), 60))
        scene = service.scene
    reported = [w for m in messages for w in m["safety"] if w.startswith("collision_")]
    assert reported and all(w.split(":")[1].endswith("/table") for w in reported)
    events = [e for e in events if e["kind"].startswith("collision_")]
    assert events and all(e["distance_m"] < 0.02 and e["pair"][1] == "table" for e in events)
    for kind in {e["kind"] for e in events}:
        assert sum(e["kind"] == kind for e in events) <= elapsed / GUARD_EVENT_INTERVAL + 1
    description = live.service.description
    oracle = CoalOracle(description.collision, Kinematics(description), scene)
    assert min(oracle.min_distance(np.array(m["q"])) for m in messages) > 0.0
