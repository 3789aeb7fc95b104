"""SimGen3: reaches targets, never beyond its velocity/acceleration limits, refuses use when not connected."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest

from app.core.errors import DeviceNotConnectedError, EmbodyError
from app.robots.factory import UnknownDriverError, make_driver
from app.robots.sim import SimGen3


@pytest.fixture
def sim(gen3):
    with SimGen3(gen3, realtime=False) as robot:
        yield robot


def _run(sim: SimGen3, steps: int) -> tuple[np.ndarray, np.ndarray]:
    qs, dqs = [], []
    for _ in range(steps):
        state = sim.step()
        qs.append(state.q)
        dqs.append(state.dq)
    return np.array(qs), np.array(dqs)


def test_reaches_a_target_and_comes_to_rest(sim, gen3):
    target = np.array(gen3.home) + np.array([0.5, -0.3, 0.2, 0.4, -0.6, 0.3, 1.0])
    assert np.array_equal(sim.send_target(target), target)
    qs, dqs = _run(sim, 250 * 3)  # 1 rad at 0.8727 rad/s: ~1.3 s
    assert np.max(np.abs(qs[-1] - target)) < 1e-9
    assert np.max(np.abs(dqs[-1])) < 1e-9
    first_arrival = np.argmax(np.max(np.abs(qs - target), axis=1) < 1e-6)
    # the slowest joint moves 1 rad: a trapezoid at 0.8727 rad/s and 5 rad/s^2 takes d/v + v/a = 1.32 s
    assert first_arrival * sim.dt == pytest.approx(1.0 / 0.8727 + 0.8727 / 5.0, abs=0.02)


def test_never_exceeds_velocity_or_acceleration_limits_even_for_jumping_targets(sim, gen3, rng):
    vmax, amax = np.array(gen3.velocity_limits), np.array(gen3.acceleration_limits)
    lo, hi = gen3.limits()
    q_prev, dq_prev = sim.read_state().q, np.zeros(7)
    worst_v = worst_a = 0.0
    for _ in range(40):
        sim.send_target(rng.uniform(lo, hi))
        for _ in range(int(rng.integers(1, 60))):  # switch targets mid-motion, often
            state = sim.step()
            v = (state.q - q_prev) / sim.dt
            a = (v - dq_prev) / sim.dt
            worst_v = max(worst_v, float(np.max(np.abs(v) / vmax)))
            worst_a = max(worst_a, float(np.max(np.abs(a) / amax)))
            assert np.allclose(state.dq, v, atol=1e-9)
            q_prev, dq_prev = state.q, v
    assert worst_v <= 1 + 1e-9 and worst_a <= 1 + 1e-9
    assert worst_v > 0.99 and worst_a > 0.99  # the limits are reached, so the test would see a breach


def test_brakes_into_the_target_without_overshoot(sim, gen3):
    start = sim.read_state().q
    target = start + np.array([2.0, 0, 0, 0, 0, 0, -0.01])
    sim.send_target(target)
    qs, _ = _run(sim, 250 * 4)
    assert np.all(qs[:, 0] <= target[0] + 1e-12) and np.all(np.diff(qs[:, 0]) >= -1e-12)
    assert np.all(qs[:, 6] >= target[6] - 1e-12)


def test_send_target_clips_to_the_hard_limits_and_reports_it(sim, gen3):
    lo, hi = gen3.limits()
    sent = sim.send_target(hi + 1.0)
    assert np.array_equal(sent, hi)
    assert np.array_equal(sim.read_state().q_target, hi)
    assert np.array_equal(sim.send_target(lo - 5.0), lo)


def test_bad_targets_raise_value_error_naming_the_problem(sim):
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        sim.send_target(np.zeros(6))
    with pytest.raises(ValueError, match=r"non-finite values at joints \[2\]"):
        sim.send_target(np.array([0, 0, np.nan, 0, 0, 0, 0]))


def test_use_before_connect_and_after_disconnect_raises(gen3):
    robot = SimGen3(gen3, realtime=False)
    with pytest.raises(DeviceNotConnectedError, match="not connected"):
        robot.read_state()
    with pytest.raises(DeviceNotConnectedError):
        robot.send_target(np.zeros(7))
    with pytest.raises(DeviceNotConnectedError):
        robot.step()
    with robot:
        assert robot.is_connected
        robot.read_state()
    assert not robot.is_connected
    with pytest.raises(DeviceNotConnectedError):
        robot.send_target(np.zeros(7))
    robot.disconnect()  # twice is fine


def test_state_reports_the_tool_pose_from_kinematics(sim, kin, gen3):
    state = sim.read_state()
    pose = kin.tool_pose(np.array(gen3.home))
    assert np.allclose(state.tool.xyz, pose.translation, atol=1e-12)
    assert np.allclose(state.tool.quat_wxyz, (0.5, 0.5, 0.5, 0.5), atol=1e-3)  # gen3.md's Home orientation
    w, x, y, z = state.tool.quat_wxyz
    assert np.allclose(pin.Quaternion(w, x, y, z).toRotationMatrix(), pose.rotation, atol=1e-9)


def test_read_state_returns_copies(sim):
    state = sim.read_state()
    state.q[:] = 99.0
    assert not np.any(sim.read_state().q == 99.0)


def test_stepped_time_advances_by_dt(sim):
    assert sim.read_state().t == 0.0
    assert sim.step(25).t == pytest.approx(0.1)


def test_step_on_a_realtime_driver_is_an_error(gen3):
    with SimGen3(gen3, realtime=True) as robot, pytest.raises(EmbodyError, match="realtime=False"):
        robot.step()


def test_realtime_thread_moves_in_real_time(gen3):
    with SimGen3(gen3, control_rate_hz=250.0) as robot:
        start = robot.read_state()
        robot.send_target(start.q + np.array([0.3, 0, 0, 0, 0, 0, 0]))
        t0 = time.monotonic()
        time.sleep(0.3)
        mid = robot.read_state()
        moved = mid.q[0] - start.q[0]
        # 0.3 s from rest: about 0.3*0.8727 - 0.8727^2/(2*5) = 0.186 rad; a loaded machine may lag a little
        assert 0.10 < moved < 0.8727 * 0.3 + 1e-6 + 0.8727 * 0.05
        assert mid.t > start.t
        while time.monotonic() - t0 < 1.5 and abs(robot.read_state().q[0] - (start.q[0] + 0.3)) > 1e-9:
            time.sleep(0.02)
        assert robot.read_state().q[0] == pytest.approx(start.q[0] + 0.3, abs=1e-9)
    assert not robot.is_connected


def test_reset_puts_the_arm_at_rest(sim, gen3):
    sim.send_target(np.zeros(7))
    sim.step(50)
    sim.reset(np.array(gen3.start))
    state = sim.read_state()
    assert np.array_equal(state.q, np.array(gen3.start)) and not np.any(state.dq)
    assert np.array_equal(state.q_target, state.q)


def test_factory_builds_a_sim_and_lists_kinds_for_an_unknown_one(gen3):
    robot = make_driver("sim", realtime=False, control_rate_hz=100.0)
    assert isinstance(robot, SimGen3) and robot.description is gen3 and robot.dt == pytest.approx(0.01)
    with pytest.raises(UnknownDriverError, match="kinds: sim"):
        make_driver("kortex")
