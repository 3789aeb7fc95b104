"""The servo loop's state sink (what `embody serve --ros2-publish` publishes from), tick by tick on a stepped arm:
one state per tick, the one the tick's target message measured, e-stop or not, none before the arm is known; a
sink that fails is logged once and dropped while the loop goes on commanding the arm; a publisher that cannot
join ROS 2 leaves the loop running without one."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from app.learning.bundle import load_bundle
from app.learning.fast_inference import FastPipeline
from app.robots.driver import RobotState
from app.ros2.participant import Ros2Error
from app.servo import process
from app.servo.messages import EStop, Model
from tests.live import require_default_bundle
from tests.servo.harness import Run
from tests.servo.test_loop import NotYetReady
from tests.teleop.helpers import wave


@pytest.fixture(scope="module")
def model() -> Model:
    return Model("shipped", FastPipeline(load_bundle(require_default_bundle())).folded())


def test_the_sink_gets_one_state_per_tick_the_one_the_target_measured_and_through_the_estop(model):
    states: list[RobotState] = []
    run = Run(model)
    run.loop.state_sink = states.append
    for k in range(200):
        if k % 4 == 0:
            run.frame(k, wave(k, 250.0))
        run.tick()
        assert len(states) == k + 1
        if k % 4 == 0:  # a tick with a target message: the sink got the very state it measured
            np.testing.assert_array_equal(states[-1].q, run.targets[-1]["q_measured"])
            np.testing.assert_array_equal(states[-1].dq, run.targets[-1]["dq_measured"])
    q = np.array([s.q for s in states])
    assert np.ptp(q, axis=0).max() > 0.01  # it followed the arm as it moved
    assert np.all(np.diff([s.t for s in states]) > 0)  # a new state each tick (the arm steps once per tick)
    run.loop.command(EStop())
    for _ in range(5):
        run.tick()
    assert run.loop.safety.estopped and len(states) == 205  # the e-stopped arm is still published


def test_nothing_reaches_the_sink_before_the_arm_is_known(model):
    driver = NotYetReady()
    states: list[RobotState] = []
    run = Run(model, driver=driver)
    run.loop.state_sink = states.append
    for _ in range(5):
        run.tick()
    assert states == []
    driver.fresh = True
    run.tick()
    assert len(states) == 1 and np.array_equal(states[0].q, driver.read_state().q)


def test_a_sink_that_fails_is_logged_once_and_dropped_and_the_loop_goes_on(model, caplog):
    calls = []

    def broken(state: RobotState) -> None:
        calls.append(state)
        raise Ros2Error("writing /joint_states failed: DDS says no")

    run = Run(model)
    run.loop.state_sink = broken
    with caplog.at_level(logging.ERROR, logger="embody.servo"):
        for k in range(100):
            run.frame(k, wave(k, 250.0))
            run.tick()
    assert len(calls) == 1 and run.loop.state_sink is None
    failures = [r for r in caplog.records if "publishing the arm's state failed" in r.getMessage()]
    assert len(failures) == 1 and "DDS says no" in failures[0].exc_text
    assert len(run.targets) == 100  # every frame still became a command and a target message
    assert np.abs(np.diff(np.array(run.commands), axis=0)).max() > 0


def test_a_publisher_that_cannot_join_ros2_leaves_the_loop_without_one(model, monkeypatch, caplog):
    from app.ros2.arm_topics import ArmPublisher

    def refuse(*args, **kwargs):
        raise Ros2Error("joining DDS domain 7 failed")

    monkeypatch.setattr(ArmPublisher, "from_settings", classmethod(refuse))
    run = Run(model, ros2_publish=True)
    with caplog.at_level(logging.ERROR, logger="embody.servo"):
        assert process._publisher(run.loop) is None
    assert run.loop.state_sink is None
    assert any("could not join ROS 2 (joining DDS domain 7 failed)" in r.getMessage() for r in caplog.records)
    run.frame(0, wave(0))
    run.tick()
    assert run.targets  # the loop runs on


def test_without_ros2_publish_there_is_no_publisher(model):
    run = Run(model)
    assert process._publisher(run.loop) is None and run.loop.state_sink is None
