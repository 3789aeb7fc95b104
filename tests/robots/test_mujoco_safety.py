"""The safety filter, the watchdog, the e-stop and the soft start, unchanged, on the physics arm.

Lock-step tests drive `SafetyFilter` and a `realtime=False` MujocoGen3 on one clock (a 250 Hz command, four
1 ms physics steps per command); the live tests run the real service with the real-time physics thread.
"""

from __future__ import annotations

import asyncio
import time

import httpx
import numpy as np
import pytest
import websockets
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from app.robots.collision_guard import make_guard
from app.robots.gen3_dynamics import SERVOS
from app.robots.mujoco_sim import MujocoGen3
from app.robots.safety import SafetyFilter
from tests.hypothesis_profiles import examples
from tests.teleop.helpers import frame, recv_json, recv_until, wave

COMMAND_DT = 0.004
STEPS_PER_COMMAND = 4


@pytest.fixture
def arm(gen3):
    with MujocoGen3(gen3, realtime=False, initial_q=np.array(gen3.start)) as robot:
        robot.step(1000)  # settle under gravity
        yield robot


def _drive(arm: MujocoGen3, safety: SafetyFilter, targets, t0: float) -> tuple[list, float]:
    """Filter and send each target at 250 Hz; returns the measured states after every physics step."""
    states, t = [], t0
    for target in targets:
        t += COMMAND_DT
        arm.send_target(safety.filter(np.asarray(target), t).q)
        for _ in range(STEPS_PER_COMMAND):
            states.append(arm.step(1))
    return states, t


def _hold(arm: MujocoGen3, seconds: float) -> list:
    return [arm.step(1) for _ in range(int(seconds / arm.dt))]


def test_soft_start_keeps_the_measured_arm_within_the_velocity_limit(arm, gen3):
    safety = SafetyFilter(gen3)
    safety.arm(arm.read_state().q, 0.0)
    far = np.array(gen3.start) + np.array([0.8, -0.5, 0.7, 0.6, -0.9, 0.6, 1.0])
    states, _ = _drive(arm, safety, [far] * 750, 0.0)  # 3 s
    speeds = np.array([np.abs(s.dq) for s in states])
    vmax = np.array(gen3.velocity_limits)
    assert np.all(speeds <= 1.05 * vmax), speeds.max(axis=0)
    assert speeds.max() > 0.8 * vmax.max()  # it did move at speed: a jump would show
    assert np.max(np.abs(states[-1].q - far)) < 0.05  # and got there


def test_estop_holds_the_moving_arm_against_gravity(arm, gen3):
    """E-stop mid-motion: the arm stops near the held command and then does not sag (< 5 mm)."""
    safety = SafetyFilter(gen3)
    safety.arm(arm.read_state().q, 0.0)
    start = np.array(gen3.start)
    motion = [start + 0.4 * np.sin(np.linspace(0, 1, 7) + k * COMMAND_DT) * np.array([1, 1, 1, 1, 1, 1, 1])
              for k in range(300)]
    states, t = _drive(arm, safety, motion, 0.0)
    assert np.max(np.abs(states[-1].dq)) > 0.1  # moving at the e-stop
    safety.estop()
    arm.send_target(safety.last_command)
    refused, _ = _drive(arm, safety, motion[::-1][:50], t)  # targets keep coming: all refused
    held = arm.read_state().q_target
    assert np.array_equal(held, safety.last_command)
    after = refused + _hold(arm, 3.0)
    settled = after[500:]  # 0.5 s after the e-stop
    z = np.array([s.tool.xyz[2] for s in settled])
    assert z[0] - z.min() < 0.005  # no sag beyond 5 mm
    drift = np.linalg.norm(np.array(settled[-1].tool.xyz) - np.array(settled[0].tool.xyz))
    assert drift < 0.001
    assert np.max(np.abs(settled[-1].dq)) < 1e-3
    kp = np.array([servo.kp for servo in SERVOS])
    offset = -settled[-1].tau / kp  # at the held command, less the servos' static gravity offset
    assert np.allclose(settled[-1].q - held, offset, atol=2e-4)


#: Draws that, without the collision guard, press the arm onto the table: the e-stop's held command lies inside
#: it, short of which the table stopped the arm. Before the friction was made to hold (app/robots/mjcf_builder.py:
#: elliptic cone, no-slip pass) the first crept along the table at 0.005 rad/s on joint 1 3 s after the e-stop
#: (144 N of contact, its servo at 51 N m, the friction force half of mu N: MuJoCo's soft friction), and the
#: second slid at 0.1 rad/s (the pyramid cone let go below mu N). In the third the joint-1 servo, saturated at
#: 105 N m toward a held command 0.42 rad away, overcomes Coulomb friction itself and drags the arm there.
PRESSED_ON_THE_TABLE = (
    ([[-1.989, 2.322, -1.996, 2.691, 0.0, -0.375, -2.074], [-2.396, 0.535, -1.142, 2.62, 0.0, 0.0, -3.0]], 0.4),
    ([[0.0, 3.0, 3.0, -1.834, 3.0, 0.008, -3.0], [0.099, 0.996, -3.0, -3.0, 3.0, -1.113, 0.344],
      [-2.596, 3.0, 0.0, 3.0, 0.0, 0.0, -0.849], [3.0, 3.0, -1.357, 0.0, -0.168, 3.0, 0.0]], 0.396),
    ([[3.0, 0.138, -0.576, -1.083, 2.926, 1.937, 0.0], [3.0, 1.619, 2.493, -1.41, -3.0, 3.0, 2.991],
      [3.0, 2.788, -2.607, 0.667, 3.0, -3.0, 1.166], [-3.0, -3.0, 0.525, 3.0, 0.603, 2.442, 3.0]], 0.4),
)


@pytest.fixture(scope="module")
def guard(gen3):
    """The service's collision guard on the physics arm's workcell (both: the default scene)."""
    return make_guard(gen3)


def _estop_after(arm: MujocoGen3, safety: SafetyFilter, gen3, targets, run_s: float) -> np.ndarray:
    """From rest at the start pose, follow each target for `run_s` through `safety`, then e-stop: the held command."""
    arm.reset(np.array(gen3.start))
    arm.step(200)
    safety.arm(arm.read_state().q, 0.0)
    t = 0.0
    for target in targets:
        _, t = _drive(arm, safety, [np.array(gen3.start) + np.array(target)] * int(run_s / COMMAND_DT + 1), t)
    safety.estop()
    arm.send_target(safety.last_command)
    return safety.last_command


@settings(max_examples=examples(15), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(st.floats(-3.0, 3.0), min_size=7, max_size=7), min_size=2, max_size=6),
       st.floats(0.0, 0.4))
@example(*PRESSED_ON_THE_TABLE[0])
@example(*PRESSED_ON_THE_TABLE[1])
@example(*PRESSED_ON_THE_TABLE[2])
def test_estop_after_any_targets_leaves_the_arm_at_rest_without_sag(arm, gen3, guard, targets, run_s):
    """Property: whatever the targets before it, filtered as the service filters them (with its collision guard),
    an e-stop brings the measured arm to rest and it holds there against gravity: no joint velocity after 1 s,
    and over the next 2 s no joint moving more than 1 mrad and less than 5 mm of sag.

    The e-stop holds the last command. The guard keeps every command out of the workcell, so no modelled object
    stops the arm short of it; where one does (no guard), the next test says what the arm does."""
    _estop_after(arm, SafetyFilter(gen3, collision=guard), gen3, targets, run_s)
    _hold(arm, 1.0)
    rest = _hold(arm, 2.0)
    event("held pressed onto the table" if rest[-1].contacts else "held clear of the table")
    z = np.array([s.tool.xyz[2] for s in rest])
    assert z[0] - z.min() < 0.005
    assert np.max(np.abs(rest[-1].dq)) < 1e-2
    assert np.max(np.abs(rest[-1].q - rest[0].q)) < 1e-3, rest[-1].q - rest[0].q


@pytest.mark.parametrize("targets, run_s", PRESSED_ON_THE_TABLE, ids=["creep", "pyramid", "dragged"])
def test_estop_pressed_onto_the_table_moves_the_arm_only_toward_the_held_command(arm, gen3, targets, run_s):
    """No guard: the targets press the arm onto the table and the e-stop holds a command inside it. Static
    friction holds the arm where the servos cannot drag it further; a servo strong enough to overcome friction
    drags it on toward the held command, never past it, and it stops there or short of it within 6 s. From 1 s
    after the e-stop (as above) it does not sag (5 mm), and once at rest it does not creep (1 mrad over the
    last 2 s)."""
    held = _estop_after(arm, SafetyFilter(gen3), gen3, targets, run_s)
    _hold(arm, 1.0)
    after = _hold(arm, 5.0)
    assert after[-1].contacts and {c.other for c in after[-1].contacts} == {"table"}  # pressed onto it
    gap = np.array([np.abs(s.q - held) for s in after[::100]])  # each joint's distance to the held command
    assert np.all(np.diff(gap, axis=0) <= 1e-3), np.diff(gap, axis=0).max(axis=0)
    z = np.array([s.tool.xyz[2] for s in after])
    assert z[0] - z.min() < 0.005
    assert np.max(np.abs(after[-1].dq)) < 1e-3
    assert np.max(np.abs(after[-1].q - after[-2000].q)) < 1e-3, after[-1].q - after[-2000].q


def _run(coro):
    return asyncio.run(asyncio.wait_for(coro, 60))


async def _sample_z(http: httpx.AsyncClient, seconds: float) -> list[float]:
    out = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        out.append((await http.get("/api/robot/state")).json()["tool"]["xyz"][2])
        await asyncio.sleep(0.02)
    return out


def test_service_on_the_physics_arm_watchdog_and_estop_hold_it(make_server):
    """The real service with the 1 kHz physics thread: frames move the arm, the watchdog holds it when they stop,
    the e-stop refuses what follows, and the held arm does not sag."""
    with make_server(driver="mujoco", watchdog_timeout=0.2) as live:
        async def scenario():
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op, \
                    httpx.AsyncClient(base_url=live.http_url) as http:
                await recv_json(op)
                for seq in range(100):
                    await op.send(frame(seq, wave(seq * 3)))
                    await asyncio.sleep(0.01)
                hold = await recv_until(robot, lambda m: m["type"] == "event" and m["kind"] == "watchdog_hold")
                await asyncio.sleep(0.5)
                watchdog_z = await _sample_z(http, 1.0)
                assert (await http.post("/api/robot/reset")).status_code == 200
                for seq in range(100, 150):
                    await op.send(frame(seq, wave(seq * 3)))
                    await asyncio.sleep(0.01)
                assert (await http.post("/api/robot/estop")).status_code == 200
                await op.send(frame(150, wave(450)))
                refused = await recv_until(robot, lambda m: m["type"] == "target" and m["seq"] == 150)
                await asyncio.sleep(0.5)
                estop_z = await _sample_z(http, 2.0)
                state = (await http.get("/api/robot/state")).json()
                return hold, watchdog_z, refused, estop_z, state

        hold, watchdog_z, refused, estop_z, state = _run(scenario())
    assert len(hold["q"]) == 7
    assert watchdog_z[0] - min(watchdog_z) < 0.005
    assert "refused_estop" in refused["safety"]
    assert estop_z[0] - min(estop_z) < 0.005, (estop_z[0], min(estop_z))
    assert state["estopped"] is True
    assert np.max(np.abs(np.array(state["dq"]))) < 0.01


def test_the_driver_setting_starts_the_physics_arm(tmp_path):
    from tests.live import run_server, server_settings

    with run_server(server_settings(tmp_path, driver="mujoco")) as live:
        health = httpx.get(f"{live.http_url}/api/health").json()
        state = httpx.get(f"{live.http_url}/api/robot/state").json()
    assert health["driver"] == "mujoco" and health["servo"]["driver"] == "MujocoGen3"
    assert health["servo"]["rate_hz"] == 1000.0  # the physics arm's own servo rate
    assert health["servo"]["collision"]["objects"] == ["table", "operator"]  # it checks the service's workcell
    assert len(state["q"]) == 7 and len(state["tau"]) == 7  # measured with dynamics
