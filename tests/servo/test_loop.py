"""The servo loop's tick (app/servo/loop.py), in this process, tick by tick on a stepped arm: hold-last-target
between frames, a burst uses only the newest frame, the e-stop before anything else, the watchdog, a link that
is not ready, a latching driver event, the model switch and the workcell swap at a tick's boundary."""

from __future__ import annotations

import numpy as np
import pytest

from app.learning.bundle import load_bundle
from app.learning.fast_inference import FastPipeline
from app.robots.driver import DriverEvent
from app.robots.sim import SimGen3
from app.robots.workcell import Box, Pose, default_scene
from app.servo.messages import (
    Activate,
    CommitScene,
    Direct,
    EStop,
    Model,
    PrepareScene,
    Reply,
    Reset,
)
from tests.live import require_default_bundle
from tests.servo.harness import Run
from tests.teleop.helpers import NEUTRAL, wave

RATE = 1000.0
PERIOD_NS = 1_000_000


@pytest.fixture(scope="module")
def model() -> Model:
    pipeline = FastPipeline(load_bundle(require_default_bundle())).folded()
    return Model("shipped", pipeline)


def test_between_frames_the_target_is_held_and_the_command_stays_within_the_filters_bounds(model):
    """A stream with 30 ms gaps and bursts of 5 frames: every tick's change stays within the velocity bound, the
    change of velocity within the acceleration bound, and the next frame after a gap brings no step."""
    run = Run(model)
    seq = 0
    for k in range(3000):  # 3 s at 1 kHz
        phase = k % 60
        if phase < 30 and phase % 5 == 0:  # 200 Hz for 30 ms ...
            run.frame(seq, wave(seq, 200.0))
            seq += 1
        elif phase == 45:  # ... then 30 ms of nothing, then a burst of 5 frames in one tick
            for _ in range(5):
                run.frame(seq, wave(seq, 200.0))
                seq += 1
        run.tick()
    q = np.array(run.commands[1:])
    v = np.diff(q, axis=0) / 1e-3
    a = np.diff(v, axis=0) / 1e-3
    vmax = np.array(run.loop.safety.vmax)
    amax = np.array(run.loop.safety.amax)
    assert np.all(np.abs(v) <= vmax + 1e-9)
    assert np.all(np.abs(a) <= amax + 1e-6)
    assert np.abs(q[-1] - q[0]).max() > 0.05  # it did follow the motion
    assert "watchdog_hold" not in run.kinds()  # 30 ms gaps are not a lapse


def test_a_burst_uses_only_the_newest_frame(model):
    run = Run(model)
    run.frame(0, NEUTRAL)
    run.tick()
    for seq in range(1, 6):
        a = list(NEUTRAL)
        a[3] += 4 * seq
        run.frame(seq, a)
    run.tick()
    assert [t["seq"] for t in run.targets] == [0, 5] and run.targets[-1]["superseded"] == [1, 2, 3, 4]
    assert run.loop.frames["used"] == 2 and run.loop.frames["superseded"] == 4
    newest = list(NEUTRAL)
    newest[3] += 20
    np.testing.assert_allclose(run.targets[-1]["q_raw"], model.pipeline(np.array(newest)), atol=1e-12)
    assert run.targets[-1]["tick"] == 1 and "late_us" in run.targets[-1]


def test_the_estop_is_applied_on_the_next_tick_before_anything_else_and_nothing_is_sent_until_a_reset(model):
    run = Run(model)
    for seq in range(200):
        run.frame(seq, wave(seq, 1000.0))
        run.tick()
    run.frame(200, wave(300, 1000.0))  # a frame and the e-stop in the same tick: the e-stop wins
    run.loop.command(EStop("test"))
    run.tick()
    assert run.loop.safety.estopped and "estop" in run.kinds()
    held = run.driver.read_state().q_target.copy()
    for seq in range(201, 400):
        run.frame(seq, wave(seq + 300, 1000.0))
        run.tick()
    np.testing.assert_array_equal(run.driver.read_state().q_target, held)  # nothing more was sent
    refused = run.targets[200:]
    assert len(refused) == 200 and all(t["safety"] == ["refused_estop"] for t in refused)  # each frame answered
    np.testing.assert_allclose([t["q"] for t in refused], [held] * 200)  # with the held pose
    run.loop.command(Reset(7))
    run.tick()
    assert run.replies[-1] == Reply(7) and not run.loop.safety.estopped and "reset" in run.kinds()
    np.testing.assert_allclose(run.loop.safety.last_command, run.driver.read_state().q, atol=1e-12)


def test_the_watchdog_holds_once_when_frames_stop(model):
    run = Run(model, watchdog_timeout=0.05)
    for seq in range(100):
        run.frame(seq, wave(seq, 1000.0))
        run.tick()
    for _ in range(49):
        run.tick()
    assert "watchdog_hold" not in run.kinds()
    for _ in range(10):
        run.tick()
    assert run.kinds().count("watchdog_hold") == 1
    held = run.loop.safety.last_command
    for _ in range(100):
        run.tick()
    np.testing.assert_array_equal(run.loop.safety.last_command, held)  # held where it stopped
    assert run.loop.safety.holding


def test_the_filter_steps_one_period_however_late_the_tick_runs(model):
    on_time, late = Run(model), Run(model)
    for seq in range(50):
        for run, late_ns in ((on_time, 0), (late, 700_000)):
            run.frame(seq, wave(seq * 10, 1000.0))
            run.tick(late_ns)
    np.testing.assert_array_equal(on_time.commands[-1], late.commands[-1])
    assert late.targets[-1]["late_us"] == 700


class NotYetReady(SimGen3):
    """A link that has no state at first, then has one, then reports a following error."""

    def __init__(self) -> None:
        super().__init__(realtime=False, control_rate_hz=RATE)
        self.fresh = False
        self.sent = 0
        self.events: list[DriverEvent] = []

    def ready(self) -> bool:
        return self.fresh

    def send_target(self, q):
        self.sent += 1
        return super().send_target(q)

    def take_events(self):
        out, self.events = self.events, []
        return out


def test_nothing_is_sent_before_the_arm_is_known_and_the_soft_start_begins_at_the_measured_pose(model):
    driver = NotYetReady()
    driver.reset(np.array(driver.description.home) + 0.1)
    run = Run(model, driver=driver)
    for seq in range(20):
        run.frame(seq, NEUTRAL)
        run.tick()
    assert driver.sent == 0 and not run.loop.safety.armed and run.targets == []
    driver.fresh = True
    run.tick()
    np.testing.assert_allclose(run.loop.safety.last_command, driver.read_state().q)  # armed where measured
    run.frame(20, NEUTRAL)
    run.tick()
    assert driver.sent == 2 and "soft_start" in run.targets[-1]["safety"]


def test_a_latching_driver_event_latches_the_estop_with_its_reason(model):
    driver = NotYetReady()
    driver.fresh = True
    run = Run(model, driver=driver)
    run.frame(0, NEUTRAL)
    run.tick()
    driver.events.append(DriverEvent("following_error", "joint_2 is 0.3 rad from its command", latch=True,
                                     extra={"joint": "joint_2"}))
    sent = driver.sent
    run.frame(1, NEUTRAL)
    run.tick()
    assert run.kinds()[-2:] == ["following_error", "estop"]
    assert run.events[-1].extra["reason"] == "following_error" and run.loop.estop_reason == "following_error"
    assert driver.sent == sent + 1  # the hold; nothing after it
    assert run.statuses[-1].estopped and run.statuses[-1].estop_reason == "following_error"


def test_a_model_switch_maps_the_next_frame_with_the_new_model(model):
    run = Run(None)
    run.frame(0, NEUTRAL)
    run.tick()
    assert run.targets == []  # no model: nothing to map with
    run.loop.command(Activate(3, model))
    run.frame(1, NEUTRAL)
    run.tick()
    assert run.replies == [Reply(3)] and [t["seq"] for t in run.targets] == [1]


def test_a_workcell_is_prepared_then_swapped_in_between_two_ticks(model):
    run = Run(model)
    scene = default_scene().model_copy(update={"objects": [
        *default_scene().objects,
        Box(name="post", shape="box", size=(0.1, 0.1, 0.5), pose=Pose(xyz=(0.4, 0.3, 0.25)))]})
    run.loop.command(PrepareScene(1, scene))
    run.tick()  # built off the tick (here: at once), its result taken by the next tick
    run.tick()
    assert run.replies == [Reply(1)] and run.loop.scene is not scene
    run.loop.command(CommitScene(2, 1))
    run.tick()
    assert run.replies[-1] == Reply(2) and run.loop.scene is scene
    assert any(entry[1] == "post" for entry in run.loop.collision.entries)
    assert "post" in run.loop.status().collision["objects"]  # and the status says so


def test_console_targets_go_through_the_same_filter_with_their_source(model):
    run = Run(model)
    far = np.array(run.driver.description.home) + 0.5
    run.loop.command(Direct(tuple(far), "demonstration"))
    run.tick()
    target = run.targets[-1]
    assert target["seq"] == -1 and target["source"] == "demonstration" and "soft_start" in target["safety"]
    step = np.abs(np.array(target["q"]) - np.array(run.driver.description.home))
    assert np.all(step <= run.loop.safety.vmax * 1e-3 + 1e-9)
