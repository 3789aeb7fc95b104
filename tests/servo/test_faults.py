"""The servo loop's process and the web process fail apart: a killed loop is told on `/ws/robot` and in health,
frames get an error rather than silence, and the loop comes back through a soft start from the measured pose; a
killed web process leaves the arm held by the loop's watchdog; the e-stop reaches the loop within one tick."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time

import httpx
import numpy as np
import websockets

from app.teleop.service import SERVO_DOWN
from tests.live import server_settings
from tests.teleop.helpers import NEUTRAL, frame, recv_until, send_paced, wave
from tests.waiting import wait_until


def _pid(http_url: str) -> int:
    return httpx.get(http_url + "/api/health").json()["servo"]["pid"]


def test_a_killed_servo_loop_is_told_frames_are_refused_and_it_comes_back_with_a_soft_start(make_server):
    with make_server() as live:
        service = live.service

        async def scenario() -> dict:
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
                await op.recv()  # welcome
                await send_paced(op, [frame(seq, wave(seq * 4)) for seq in range(150)], 100.0)
                await recv_until(robot, lambda m: m["type"] == "target" and m["seq"] == 149)
                await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "watchdog_hold", 5)
                await asyncio.sleep(0.3)  # held, and at rest
                before = np.array(service.arm.measured["q"])
                os.kill(_pid(live.http_url), signal.SIGKILL)
                down = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "servo_down", 10)
                health = httpx.get(live.http_url + "/api/health").json()
                await op.send(frame(150, NEUTRAL))
                refused = await recv_until(op, lambda m: m["type"] == "error", 5)
                up = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "servo_up", 60)
                await op.send(frame(151, NEUTRAL))
                first = await recv_until(robot, lambda m: m["type"] == "target" and m["seq"] == 151, 5)
                return {"before": before, "down": down, "health": health, "refused": refused, "up": up,
                        "first": first, "after": httpx.get(live.http_url + "/api/health").json()}

        got = asyncio.run(asyncio.wait_for(scenario(), 120))
    assert "ended" in got["down"]["detail"] and got["health"]["servo"]["alive"] is False
    assert got["refused"]["seq"] == 150 and got["refused"]["detail"] == SERVO_DOWN
    assert got["after"]["servo"]["alive"] is True and got["after"]["servo"]["restarts"] == 1
    first = got["first"]
    assert "soft_start" in first["safety"]  # resumed through a soft start...
    # ...from where the arm was measured (the simulated arm starts again where the last loop left it; the web
    # process's last status of it is at most a few ticks old)
    np.testing.assert_allclose(first["q_measured"], got["before"], atol=1e-3)
    step = np.abs(np.array(first["q"]) - np.array(first["q_measured"]))
    assert step.max() < 0.01  # no jump toward the target


def test_a_killed_web_process_leaves_the_arm_held_by_the_loops_watchdog(tmp_path):
    settings = server_settings(tmp_path)
    env = {**os.environ, "EMBODY_MODELS_DIR": str(settings.models_dir),
           "EMBODY_RECORDINGS_DIR": str(settings.recordings_dir)}
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    web = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-viser", "--port", str(port),
                            "--log-level", "warning"], env=env, stderr=subprocess.PIPE, text=True)
    try:
        url = f"http://127.0.0.1:{port}"
        def up() -> bool:
            try:
                return httpx.get(url + "/api/health").json()["servo"]["alive"]
            except httpx.HTTPError:
                return False

        wait_until(up, 120, interval=0.2, what="the service and its servo loop")
        servo = _pid(url)

        async def stream() -> None:
            async with websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
                await op.recv()
                await send_paced(op, [frame(seq, wave(seq * 8)) for seq in range(100)], 100.0)

        asyncio.run(stream())  # the arm is moving when its web process dies
        web.kill()
        gone = time.monotonic()
        wait_until(lambda: not os.path.exists(f"/proc/{servo}") or _zombie(servo), 10, what="the servo loop to end")
        ended_after = time.monotonic() - gone
        stderr = web.stderr.read()
    finally:
        web.kill()
        web.wait(10)
    line = [ln for ln in stderr.splitlines() if ln.startswith("servo: the web process went away")]
    assert line, stderr[-2000:]
    held = json.loads(line[0].split("max |dq| ")[1].split()[0])
    assert held < 1e-3  # at rest: the watchdog held it, then the driver was disconnected
    assert ended_after < 5.0


def _zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] == "Z"
    except OSError:
        return True


def test_the_estop_reaches_the_servo_loop_within_one_tick(make_server):
    with make_server() as live:
        async def scenario() -> list[dict]:
            events = []
            async with websockets.connect(live.robot_url) as robot, httpx.AsyncClient(base_url=live.http_url) as http:
                for _ in range(10):
                    assert (await http.post("/api/robot/estop")).status_code == 200
                    events.append(await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "estop"))
                    assert (await http.post("/api/robot/reset")).status_code == 200
            return events

        events = asyncio.run(asyncio.wait_for(scenario(), 60))
        period_us = 1e6 / live.service.servo.ready.rate_hz
    for e in events:
        # from the web process's send to the tick that applied it: the wait for the next tick, and that tick's own
        # lateness
        assert e["delay_us"] <= period_us + e["late_us"] + 200, e
    assert [e["reason"] for e in events] == ["api"] * 10
