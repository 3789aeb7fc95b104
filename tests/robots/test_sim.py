"""SimGen3: reaches targets, never beyond its velocity/acceleration limits, refuses use when not connected."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest

from app.core.errors import DeviceNotConnectedError, EmbodyError
from app.core.jit import interpreted
from app.robots.description import get_robot
from app.robots.factory import UnknownDriverError, make_driver
from app.robots.sim import SimGen3, advance, clip_target
from tests.waiting import wait_until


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
        wait_until(lambda: abs(robot.read_state().q[0] - (start.q[0] + 0.3)) <= 1e-9, 1.5 - (time.monotonic() - t0),
                   interval=0.02, what="joint 1 at its target")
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


def _numpy_step(q, dq, target, vmax, amax, dt):
    """The numpy law `SimGen3._advance` ran before it was compiled (with `planning.braking_speed`), kept here as
    the reference the kernel must reproduce bit for bit."""
    def braking_speed(distance, accel, dt):
        adt = accel * dt
        m = np.floor((np.sqrt(1.0 + 8.0 * distance / (dt * adt)) - 1.0) / 2.0)
        return (distance / dt + adt * m * (m + 1.0) / 2.0) / (m + 1.0)

    error = target - q
    reachable = np.minimum(vmax, braking_speed(np.abs(error), amax, dt))
    desired = np.sign(error) * reachable
    dv = np.clip(desired - dq, -amax * dt, amax * dt)
    dq = np.clip(dq + dv, -vmax, vmax)
    q = q + dq * dt
    return q, dq


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()  # -0.0 and 0.0 differ here


@pytest.mark.parametrize("name", ["gen3", "panda"])  # panda: a different speed limit per joint
def test_compiled_step_is_bit_identical_to_the_numpy_law(name, rng):
    desc = get_robot(name)
    lo, hi = desc.limits()
    vmax, amax = np.array(desc.velocity_limits), np.array(desc.acceleration_limits)
    dt = 1.0 / 250.0
    source = interpreted(advance)
    steps = 0
    for trial in range(200):
        q = rng.uniform(lo, hi)
        dq = rng.uniform(-vmax, vmax) * rng.choice([0.0, 0.1, 1.0])
        # far targets, targets within a few braking steps, and joints exactly on target
        target = q + rng.choice([1.0, 1e-3, 1e-6, 0.0], size=q.shape) * rng.uniform(-1.0, 1.0, size=q.shape)
        ref_q, ref_dq = q.copy(), dq.copy()
        fast_q, fast_dq = q.copy(), dq.copy()
        for _ in range(int(rng.integers(1, 40))):
            ref_q, ref_dq = _numpy_step(ref_q, ref_dq, target, vmax, amax, dt)
            advance(fast_q, fast_dq, target, vmax, amax, dt, 1)
            steps += 1
            assert _bits(fast_q) == _bits(ref_q) and _bits(fast_dq) == _bits(ref_dq), (trial, steps)
        n = trial % 3 + 1  # a few more steps in one call of the same source run by Python
        source(fast_q, fast_dq, target, vmax, amax, dt, n)
        for _ in range(n):
            ref_q, ref_dq = _numpy_step(ref_q, ref_dq, target, vmax, amax, dt)
        assert _bits(fast_q) == _bits(ref_q) and _bits(fast_dq) == _bits(ref_dq), trial
    assert steps > 3000


def test_stepping_n_at_once_equals_n_single_steps(gen3, rng):
    lo, hi = gen3.limits()
    with SimGen3(gen3, realtime=False) as one, SimGen3(gen3, realtime=False) as many:
        for _ in range(20):
            target = rng.uniform(lo, hi)
            one.send_target(target)
            many.send_target(target)
            n = int(rng.integers(1, 60))
            for _ in range(n):
                a = one.step()
            b = many.step(n)
            assert _bits(a.q) == _bits(b.q) and _bits(a.dq) == _bits(b.dq) and a.t == b.t


def test_send_target_clips_like_np_clip_into_a_new_array(sim, gen3, rng):
    lo, hi = gen3.limits()
    for _ in range(200):
        target = rng.uniform(lo - 1.0, hi + 1.0)
        sent = sim.send_target(target)
        assert _bits(sent) == _bits(np.clip(target, lo, hi))
        assert sent is not target
    sent[:] = 0.0  # the caller owns what it got back: the driver's target does not change with it
    assert _bits(sim.read_state().q_target) == _bits(np.clip(target, lo, hi))
    assert np.array_equal(sim.send_target(list(gen3.home)), np.array(gen3.home))  # lists, ints, views
    assert np.array_equal(sim.send_target(np.zeros(7, dtype=np.int64)), np.zeros(7))
    assert np.array_equal(sim.send_target(np.zeros((7, 2))[:, 0]), np.zeros(7))
    with pytest.raises(ValueError, match=r"non-finite values at joints \[0, 5\]"):
        sim.send_target(np.array([np.inf, 0, 0, 0, 0, -np.inf, 0]))
    assert np.array_equal(sim.read_state().q_target, np.zeros(7))  # a refused target is never stored
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        sim.send_target(np.zeros((1, 7)))


def test_clip_target_refuses_non_finite_values_without_writing(gen3):
    lo, hi = gen3.limits()
    out = np.full(7, 5.0)
    assert not clip_target(np.array([0, 0, 0, np.nan, 0, 0, 0.0]), lo, hi, out)
    assert np.all(out == 5.0)
    assert clip_target(np.full(7, -0.0), lo, hi, out)
    assert _bits(out) == _bits(np.clip(np.full(7, -0.0), lo, hi))


def test_read_state_tool_pose_is_pinocchios_along_a_motion(sim, kin, gen3, rng):
    lo, hi = gen3.limits()
    for _ in range(20):
        sim.send_target(rng.uniform(lo, hi))
        state = sim.step(int(rng.integers(1, 100)))
        pose = kin.tool_pose(state.q)
        quat = pin.Quaternion(pose.rotation)
        assert np.abs(np.array(state.tool.xyz) - pose.translation).max() <= 1e-12
        assert np.abs(np.array(state.tool.quat_wxyz) - [quat.w, quat.x, quat.y, quat.z]).max() <= 1e-12
        assert all(type(v) is float for v in (*state.tool.xyz, *state.tool.quat_wxyz))
