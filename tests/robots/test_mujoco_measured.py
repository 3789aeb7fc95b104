"""The measured state beside the commanded one: `/ws/robot` targets and `GET /api/robot/state` on both drivers."""

from __future__ import annotations

import httpx
import numpy as np

from app.robots.mujoco_sim import MujocoGen3
from app.robots.sim import SimGen3
from app.servo.messages import Direct
from app.wire.messages import TargetMessage
from tests.servo.harness import Run

Q_ABOVE = np.deg2rad([0.0, 85.0, 0.0, 130.0, 0.0, 80.0, 0.0])  # the wrist 29 mm above the table
Q_THROUGH_TABLE = np.deg2rad([0.0, 110.0, 0.0, 105.0, 0.0, 80.0, 0.0])


def _session(driver, script) -> list[dict]:
    """Run `script(run)` on a servo loop in this process (250 Hz ticks, the arm stepped 4 ms per tick); return
    its targets. Collision checking off: these sessions command the arm into the simulated table on purpose, to
    measure the contact (the guard would hold it before, tests/robots/test_collision_guard.py)."""
    run = Run(None, driver=driver, rate=250.0, steps=4 if isinstance(driver, MujocoGen3) else 1, collision=False)
    script(run)
    return run


def _move_then_press(run: Run) -> None:
    """Ramp to a pose above the table, then command one through it, a console target every tick."""
    for q in (Q_ABOVE, Q_THROUGH_TABLE):
        for _ in range(500):
            run.loop.command(Direct(tuple(q)))
            run.tick()


def test_targets_carry_the_measured_physics_state(gen3):
    driver = MujocoGen3(gen3, realtime=False, initial_q=Q_ABOVE + np.array([0.0, -0.4, 0.0, 0.4, 0.0, -0.4, 0.0]))
    targets = _session(driver, _move_then_press).targets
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


def test_kinematic_driver_reports_no_torques_and_no_contacts(gen3):
    def script(run):
        for _ in range(50):
            run.loop.command(Direct(tuple(np.array(gen3.home) + 0.3)))
            run.tick()

    targets = _session(SimGen3(gen3, realtime=False, control_rate_hz=250.0), script).targets
    assert all(m["tau"] is None and m["contacts"] == [] for m in targets)
    measured = np.array([m["q_measured"] for m in targets])
    assert np.all(np.diff(measured[1:, 0]) > 0)  # the kinematic arm moves toward the target...
    # ...close behind its command: its own braking law follows a moving target at a small lag (this ramp: 0.037
    # rad; a command at full speed would be followed at most v^2 / 2a = 0.076 rad behind)
    assert np.max(np.abs(measured - np.array([m["q"] for m in targets]))) < 0.05


def test_robot_state_route_adds_the_measured_fields_and_keeps_the_old_ones(make_server):
    with make_server(driver="mujoco") as live:
        state = httpx.get(f"{live.http_url}/api/robot/state").json()
    for key in ("t", "q", "dq", "q_target", "tool", "joint_names", "estopped", "holding", "armed"):
        assert key in state
    assert state["q_measured"] == state["q"] and state["dq_measured"] == state["dq"]
    assert state["tool_measured"] == state["tool"]
    assert len(state["tau"]) == 7 and abs(state["tau"][1]) > 1.0
    assert state["contacts"] == []
