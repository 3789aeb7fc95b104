"""Joint-space plans: limits respected after resampling, endpoints exact, planner-like uneven timing."""

from __future__ import annotations

import numpy as np
import pytest

from app.robots.planning import plan_joint_trajectory, resample


def _random_case(rng: np.random.Generator):
    scale = rng.choice([0.01, 0.1, 1.0])
    q0 = rng.uniform(-3, 3, 7)
    q1 = q0 + rng.uniform(-3, 3, 7) * scale
    return q0, q1, rng.uniform(0.3, 1.5, 7), rng.uniform(1.0, 10.0, 7)


@pytest.mark.parametrize("rate_hz", [10.0, 250.0, 1000.0])
def test_resampled_plan_stays_within_velocity_limits(rng, rate_hz):
    worst = 0.0
    for _ in range(200):
        q0, q1, vmax, amax = _random_case(rng)
        t, q = resample(*plan_joint_trajectory(q0, q1, vmax, amax), rate_hz)
        speed = np.abs(np.diff(q, axis=0)) * rate_hz
        worst = max(worst, float(np.max(speed / vmax)))
    assert worst <= 1.05
    assert worst > 0.5  # the plans do move at a good fraction of the limit (not trivially slow)


def test_resampled_plan_acceleration_is_near_the_limit_not_beyond_it(rng):
    # The plan itself is exactly trapezoidal; the C2 spline rings a little at the phase switches.
    worst = 0.0
    for _ in range(200):
        q0, q1, vmax, amax = _random_case(rng)
        _, q = resample(*plan_joint_trajectory(q0, q1, vmax, amax), 1000.0)
        acc = np.diff(q, 2, axis=0) * 1000.0**2
        worst = max(worst, float(np.max(np.abs(acc) / amax)))
    assert 0.9 < worst < 1.4


def test_plan_timing_is_minimum_time_for_the_slowest_joint():
    q0, q1 = np.zeros(7), np.array([2.0, 0.5, 0, 0, 0, 0, 0])
    times, q = plan_joint_trajectory(q0, q1, 1.0, 4.0)
    # joint 1 limits: accelerate 0.25 s to 1 rad/s (0.125 rad), cruise 1.75 rad, brake 0.25 s -> 2.25 s
    assert times[-1] == pytest.approx(2.25, abs=1e-9)
    assert np.allclose(q[:, 1], q[:, 0] / 4.0)  # synchronised on one straight line


def test_endpoints_are_exact_and_times_uneven(rng):
    q0, q1, vmax, amax = rng.uniform(-2, 2, 7), rng.uniform(-2, 2, 7), np.full(7, 0.8727), np.full(7, 5.0)
    times, q = plan_joint_trajectory(q0, q1, vmax, amax)
    assert np.array_equal(q[0], q0) and np.array_equal(q[-1], q1)
    assert times[0] == 0.0 and np.all(np.diff(times) > 0)
    steps = np.diff(times)
    assert steps.max() / steps.min() > 1.5  # a planner's uneven steps, not a fixed rate
    t, qs = resample(times, q, 10.0)
    assert np.array_equal(qs[0], q0) and np.array_equal(qs[-1], q1)
    assert np.allclose(np.diff(t), 0.1) and t[-1] >= times[-1]


def test_zero_length_plan_is_one_sample():
    times, q = plan_joint_trajectory(np.ones(7), np.ones(7), 1.0, 1.0)
    t, qs = resample(times, q, 10.0)
    assert times.shape == (1,) and qs.shape == (1, 7) and t[0] == 0.0


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="same length"):
        plan_joint_trajectory(np.zeros(7), np.zeros(6), 1.0, 1.0)
    with pytest.raises(ValueError, match="positive"):
        plan_joint_trajectory(np.zeros(7), np.ones(7), 0.0, 1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        resample(np.array([0.0, 1.0]), np.zeros((2, 7)), 0.0)


def test_scalar_braking_law_is_the_array_law():
    from app.robots.planning import braking_speed, braking_speed_scalar

    rng = np.random.default_rng(5)
    d = rng.uniform(0, 3, 2000) * rng.choice([0.0, 1e-9, 1.0, 10.0], 2000)
    a = rng.uniform(0.5, 10, 2000)
    dt = rng.uniform(1e-6, 0.05, 2000)
    expected = braking_speed(d, a, dt)
    got = np.array([braking_speed_scalar(float(x), float(y), float(z)) for x, y, z in zip(d, a, dt, strict=True)])
    assert np.array_equal(got, expected)
