"""`embody serve --driver ros2` on the stand-in robot (`embody robot ros2`), two processes over real DDS on
loopback, through the servo loop: frames move the arm, health and `/ws/robot` show the link, the e-stop holds
the arm where it is measured and nothing more is sent, a stand-in that vanishes is stale (an event, the e-stop
latched with that reason), and after it comes back the service waits for a reset and soft-starts."""

from __future__ import annotations

import asyncio
import json

import httpx
import numpy as np
import websockets

from app.console.panel_actions import PanelActions
from tests.live import fresh_status, run_server, server_settings
from tests.robots.test_ros2_standin import StandIn
from tests.ros2.loopback import NAMESPACE
from tests.teleop.helpers import frame, recv_until, send_paced, wave
from tests.waiting import wait_until


def _health(live) -> dict:
    return httpx.get(live.http_url + "/api/health").json()


def _link_ready(live) -> bool:
    return bool((_health(live).get("link") or {}).get("ready"))


def test_the_console_drives_the_stand_in_over_dds_and_a_vanished_stand_in_latches_until_a_reset(tmp_path):
    standin = StandIn(tmp_path)
    try:
        # a loaded CI machine delays DDS now and then: a stale timeout of 0.5 s keeps such a delay from reading as
        # a vanished peer (the stand-in killed below is stale after it all the same)
        settings = server_settings(tmp_path, driver="ros2", ros2_namespace=NAMESPACE, ros2_stale_timeout=0.5)
        with run_server(settings) as live:
            wait_until(lambda: _link_ready(live), 30, what="the stand-in's /joint_states")
            health = _health(live)
            assert health["servo"]["driver"] == "Ros2Arm" and health["link"]["connected"]

            async def stream(seq0: int, n: int) -> list[dict]:
                targets = []
                async with websockets.connect(live.robot_url) as robot, \
                        websockets.connect(live.operator_url) as op:
                    await op.recv()

                    async def read() -> None:
                        async for text in robot:
                            msg = json.loads(text)
                            if msg["type"] == "target":
                                targets.append(msg)

                    reader = asyncio.create_task(read())
                    await send_paced(op, [frame(seq0 + k, wave(2 * (seq0 + k))) for k in range(n)], 100.0)
                    await asyncio.sleep(0.3)
                    reader.cancel()
                return targets

            targets = asyncio.run(stream(0, 300))
            assert targets and "soft_start" in targets[0]["safety"]
            measured = np.array([t["q_measured"] for t in targets])
            assert np.ptp(measured, axis=0).max() > 0.05  # the stand-in's arm moved with the frames

            def settled() -> bool:  # the frames stopped: the arm arrives where the loop holds its command
                state = httpx.get(live.http_url + "/api/robot/state").json()
                return np.abs(np.array(state["q"]) - np.array(state["q_target"])).max() < 0.02

            wait_until(settled, 10, what="the stand-in's arm at its held command")
            status_md = PanelActions(live.service).state().status_md  # the console shows the link
            assert "arm link connected" in status_md and "largest following error" in status_md

            # the e-stop: held where measured, nothing more sent
            assert httpx.post(live.http_url + "/api/robot/estop").status_code == 200
            wait_until(lambda: fresh_status(live.service).estopped, 5)
            sent = _health(live)["link"]["commands_sent"]
            asyncio.run(stream(300, 50))
            assert _health(live)["link"]["commands_sent"] == sent
            assert httpx.post(live.http_url + "/api/robot/reset").status_code == 200

            # the stand-in vanishes: stale, the e-stop latched with that reason, a reset refused while it is away
            async def vanish() -> dict:
                async with websockets.connect(live.robot_url) as robot:
                    standin.kill()
                    return await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "estop", 10)

            estop = asyncio.run(vanish())
            assert estop["reason"] == "driver_stale"
            health = _health(live)
            assert health["estopped"] and health["estop_reason"] == "driver_stale" and health["link"]["stale"]
            refused = httpx.post(live.http_url + "/api/robot/reset")
            assert refused.status_code == 409 and "not known" in refused.json()["detail"]

            # back: it waits for the reset, then soft-starts from where the arm is measured
            standin = StandIn(tmp_path)
            wait_until(lambda: (_health(live)["link"]["state_age_ms"] or 1e9) < 50, 30,
                       what="the stand-in's state again")
            assert _health(live)["estopped"] and not _link_ready(live)  # still latched: only a reset resumes
            assert httpx.post(live.http_url + "/api/robot/reset").status_code == 200
            wait_until(lambda: _link_ready(live), 10)
            again = asyncio.run(stream(350, 50))
            assert again and "soft_start" in again[0]["safety"]
    finally:
        standin.kill()
