"""The measured state beside the commanded one: `/ws/robot` targets and `GET /api/robot/state` on both drivers."""

from __future__ import annotations

import asyncio
import time

import httpx
import numpy as np
import orjson

from app.robots.mujoco_sim import MujocoGen3
from app.robots.sim import SimGen3
from app.teleop.service import TeleopService
from app.wire.messages import TargetMessage
from tests.live import server_settings

Q_ABOVE = np.deg2rad([0.0, 85.0, 0.0, 130.0, 0.0, 80.0, 0.0])  # the wrist 29 mm above the table
Q_THROUGH_TABLE = np.deg2rad([0.0, 110.0, 0.0, 105.0, 0.0, 80.0, 0.0])


def _session(tmp_path, driver, script) -> tuple[TeleopService, list[dict]]:
    """Run `script(service, driver)` on a started in-process service; return the targets subscribers got."""
    # collision checking off: these sessions command the arm into the simulated table on purpose, to measure
    # the contact (the guard would hold it before, tests/robots/test_collision_guard.py)
    service = TeleopService(server_settings(tmp_path, subscriber_queue=5000, collision=False), driver=driver)
    got: list[dict] = []

    async def run() -> None:
        await service.start()
        try:
            sub = service.hub.subscribe()
            script(service, driver)
            got.extend(m for m in (orjson.loads(t) for t in sub.queue) if m["type"] == "target")
        finally:
            await service.stop()

    asyncio.run(asyncio.wait_for(run(), 60))
    return service, got


def _move_then_press(service: TeleopService, driver: MujocoGen3) -> None:
    """Ramp to a pose above the table, then command one through it, 250 commands a second of both clocks (the
    safety filter's is the wall clock; each command is followed by 4 ms of physics)."""
    next_tick = time.perf_counter()
    for q in (Q_ABOVE, Q_THROUGH_TABLE):
        for _ in range(500):
            next_tick += 0.004
            time.sleep(max(0.0, next_tick - time.perf_counter()))
            service.command_direct(q)
            driver.step(4)


def test_targets_carry_the_measured_physics_state(tmp_path, gen3):
    driver = MujocoGen3(gen3, realtime=False, initial_q=Q_ABOVE + np.array([0.0, -0.4, 0.0, 0.4, 0.0, -0.4, 0.0]))
    service, targets = _session(tmp_path, driver, _move_then_press)
    assert len(targets) == 1000
    for msg in targets:
        TargetMessage.model_validate(msg)
    q = np.array([m["q"] for m in targets])
    measured = np.array([m["q_measured"] for m in targets])
    lag = np.max(np.abs(q - measured), axis=1)
    assert lag[:250].max() > 0.02  # while it moves, the arm is behind its command
    # and it arrives, within the servos' static gravity offset (tau / kp: up to 0.02 rad at the shoulder here)
    assert np.max(np.abs(np.array(targets[499]["q_measured"]) - Q_ABOVE)) < 0.03
    assert not targets[499]["contacts"]  # above the table: nothing but the servos holds it there
    assert all(len(m["tau"]) == 7 for m in targets)
    assert abs(targets[499]["tau"][1]) > 5.0  # the shoulder holds the arm up
    pressing = targets[-1]
    assert pressing["contacts"] and {c["other"] for c in pressing["contacts"]} == {"table"}
    assert all(c["force"] > 0 for c in pressing["contacts"])
    assert pressing["tool_measured"]["xyz"][2] > -0.005  # the measured tool rests on the table...
    assert pressing["tool"]["xyz"][2] < -0.04  # ...while the commanded one is inside it
    assert not targets[0]["contacts"]
    assert service.live.snapshot.q_measured is not None
    assert np.allclose(service.live.snapshot.q_measured, measured[-1])


def test_kinematic_driver_reports_no_torques_and_no_contacts(tmp_path, gen3):
    driver = SimGen3(gen3, realtime=False)

    def script(service, sim):
        for _ in range(50):
            service.command_direct(np.array(gen3.home) + 0.3)
            sim.step()

    _, targets = _session(tmp_path, driver, script)
    assert all(m["tau"] is None and m["contacts"] == [] for m in targets)
    measured = np.array([m["q_measured"] for m in targets])
    assert np.all(np.diff(measured[:, 0]) > 0)  # the kinematic arm moves toward the target...
    # ...at most one filter step behind its command (vmax * the filter's max_dt = 0.044 rad)
    assert np.max(np.abs(measured - np.array([m["q"] for m in targets]))) < 0.05


def test_robot_state_route_adds_the_measured_fields_and_keeps_the_old_ones(make_server):
    with make_server(driver=MujocoGen3()) as live:
        state = httpx.get(f"{live.http_url}/api/robot/state").json()
    for key in ("t", "q", "dq", "q_target", "tool", "joint_names", "estopped", "holding", "armed"):
        assert key in state
    assert state["q_measured"] == state["q"] and state["dq_measured"] == state["dq"]
    assert state["tool_measured"] == state["tool"]
    assert len(state["tau"]) == 7 and abs(state["tau"][1]) > 1.0
    assert state["contacts"] == []
