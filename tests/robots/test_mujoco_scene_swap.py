"""A new workcell becomes the physics arm's contact geometry: `MujocoGen3.prepare_scene` and `PUT /api/scene`
rebuild the model whole, carry the arm's state across, and leave the old one when the build fails."""

from __future__ import annotations

import math
import time

import httpx
import numpy as np
import pytest

import app.robots.mujoco_sim as mujoco_sim
from app.robots.driver import SceneModelError
from app.robots.mujoco_sim import MujocoGen3
from app.robots.workcell import Box, Pose, Scene, default_scene, load_scene
from tests.waiting import wait_until

#: A 10 cm box on the tool's path when the base turns the home pose by -60 deg (the tool sweeps a 0.457 m
#: radius at 0.434 m high, from 0 to +60 deg about z): centred at +30 deg.
BOX = Box(name="box", shape="box", size=(0.1, 0.1, 0.1),
          pose=Pose(xyz=(0.457 * math.cos(math.radians(30)), 0.457 * math.sin(math.radians(30)), 0.434)))
TURN = np.deg2rad([-60.0, 0, 0, 0, 0, 0, 0])


def _with_box() -> Scene:
    return Scene(objects=[*default_scene().objects, BOX])


def _turn(arm: MujocoGen3, steps: int = 1500):
    arm.send_target(arm.read_state().q_target + TURN)
    return arm.step(steps)


def test_the_box_swapped_in_stops_the_arm_and_its_contacts_name_it(gen3):
    with MujocoGen3(gen3, realtime=False) as free:
        assert _turn(free).q[0] == pytest.approx(TURN[0], abs=0.01)  # without it the base turns all the way
    with MujocoGen3(gen3, realtime=False) as arm:
        arm.prepare_scene(_with_box())()
        state = _turn(arm)
    assert state.q[0] > TURN[0] + math.radians(25)  # stopped on the box, at about -22 deg
    assert {c.other for c in state.contacts} == {"box"} and all(c.force > 10.0 for c in state.contacts)
    assert arm.scene.objects[-1].name == "box"


def test_the_swap_carries_the_state_across_mid_motion(gen3):
    with MujocoGen3(gen3, realtime=False) as arm:
        arm.send_target(arm.read_state().q + TURN)
        before = arm.step(150)
        assert abs(before.dq[0]) > 0.3  # moving
        old_model = arm.model
        arm.prepare_scene(_with_box())()
        after = arm.read_state()
        assert arm.model is not old_model
        np.testing.assert_array_equal(after.q, before.q)
        np.testing.assert_array_equal(after.dq, before.dq)
        np.testing.assert_array_equal(after.q_target, before.q_target)
        assert after.t == before.t
        # and it goes on from there: one step moves it by about dq * dt, not a jump
        nxt = arm.step(1)
        assert np.max(np.abs(nxt.q - before.q)) < 2 * np.max(np.abs(before.dq)) * arm.dt + 1e-6


def test_a_failed_build_leaves_the_running_model(gen3, monkeypatch):
    with MujocoGen3(gen3, realtime=False) as arm:
        model, scene = arm.model, arm.scene
        monkeypatch.setattr(mujoco_sim, "build_gen3_mjcf", lambda *a, **k: "<mujoco><worldbody><bad/></mujoco>")
        with pytest.raises(SceneModelError, match="physics simulation cannot take this scene"):
            arm.prepare_scene(_with_box())
        assert arm.model is model and arm.scene is scene
        assert _turn(arm).q[0] == pytest.approx(TURN[0], abs=0.01)  # and it runs on, box-free


def test_the_physics_thread_swaps_between_two_batches(gen3):
    with MujocoGen3(gen3, control_rate_hz=250.0) as arm:
        swap = arm.prepare_scene(_with_box())
        arm.send_target(arm.read_state().q + TURN)
        time.sleep(0.02)  # moving, not yet at the box
        before = arm.read_state()
        swap()
        wait_until(lambda: arm.scene.objects[-1].name == "box", 5.0, interval=0.005, what="the box swapped in")
        after = arm.read_state()
        assert arm.scene.objects[-1].name == "box"
        # no jump: at most the motion at the measured speeds over the time between the two reads
        speed = np.maximum(np.abs(before.dq), np.abs(after.dq))
        assert np.all(np.abs(after.q - before.q) <= 1.5 * speed * (after.t - before.t + 2 * arm.dt) + 1e-6)
        wait_until(lambda: arm.read_state().contacts, 5.0, what="the arm touching the box")
        assert {c.other for c in arm.read_state().contacts} == {"box"}


def test_put_scene_rebuilds_the_physics_and_the_arm_driven_into_the_box_stops_on_it(make_server, tmp_path):
    """Through the live service (the physics arm in the servo loop's process): PUT /api/scene, then a console
    command turning the base into the box. Collision checking off: the arm is driven into the box on purpose,
    for the physics to stop it."""
    with make_server(driver="mujoco", scene=tmp_path / "scene.json", collision=False) as live:
        service = live.service
        r = httpx.put(live.http_url + "/api/scene", json=_with_box().model_dump(mode="json"))
        assert r.status_code == 200, r.text
        q = np.array(service.arm.q_target)
        for _ in range(375):  # 1.5 s of console targets at 250 Hz
            service.command_direct(q + TURN)
            time.sleep(0.004)
        wait_until(lambda: service.arm.measured["contacts"], 5.0, what="the arm touching the box")
        state = httpx.get(live.http_url + "/api/robot/state").json()
    assert state["q_target"][0] == pytest.approx(TURN[0], abs=1e-6)  # the command got there...
    assert state["q"][0] > TURN[0] + math.radians(25)  # ...the arm did not
    assert {c["other"] for c in state["contacts"]} == {"box"}
    assert [o.name for o in load_scene(tmp_path / "scene.json").objects] == ["table", "operator", "box"]


def test_a_scene_the_physics_cannot_take_changes_nothing(gen3, monkeypatch):
    """In the servo loop (this process, the physics arm stepped): a build that fails is answered with its error,
    and the arm's model and the loop's scene stay as they were."""
    from app.servo.messages import PrepareScene
    from tests.servo.harness import Run

    driver = MujocoGen3(gen3, realtime=False)
    run = Run(None, driver=driver, rate=250.0, steps=4, collision=False)
    model, scene = driver.model, run.loop.scene
    monkeypatch.setattr(mujoco_sim, "build_gen3_mjcf", lambda *a, **k: "<mujoco><bad>")
    run.loop.command(PrepareScene(1, _with_box()))
    run.tick()
    run.tick()
    [reply] = run.replies
    assert reply.kind == "SceneModelError" and "physics simulation cannot take this scene" in reply.error
    assert driver.model is model and run.loop.scene is scene
    assert driver.scene.objects[-1].name == "operator"
