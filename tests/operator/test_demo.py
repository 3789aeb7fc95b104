"""The demo operator that drives `embody serve --demo`."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from app.operator.angles import out_of_range
from app.operator.demo import DemoOperator


@pytest.fixture(scope="module")
def demo() -> DemoOperator:
    return DemoOperator(profile=1, seed=0)


def test_frames_come_at_the_rate_and_stay_plausible(demo):
    frames = list(itertools.islice(demo.frames(), 6000))
    t = np.array([f[0] for f in frames])
    a = np.array([f[1] for f in frames])
    assert a.shape == (6000, 12)
    assert np.all(np.diff(t) > 0)
    assert np.median(np.diff(t)) == pytest.approx(1 / 60.0, rel=0.02)
    assert not any(out_of_range(row) for row in a)
    assert np.ptp(a, axis=0).max() > 30.0  # the arm actually moves


def test_the_loop_wraps_smoothly_and_time_keeps_counting(demo):
    n = demo.frame_count
    frames = list(itertools.islice(demo.frames(), n + 5))
    last, first_again = frames[n - 1], frames[n]
    assert first_again[0] > last[0]
    assert first_again[0] == pytest.approx(demo.duration_s + frames[0][0])
    assert np.abs(first_again[1] - last[1]).max() < 5.0  # back at the start pose: no jump at the wrap
    assert demo.duration_s > 300.0  # all 86 actions


def test_a_frame_costs_microseconds(demo):
    # A frame is a list lookup: measured 0.49-0.77 us per frame at load average 8 on 2 cores. The best of five
    # runs of 20,000 frames (preemption only lengthens a run) must stay under 3 us, 4x the slowest seen.
    runs = []
    for _ in range(5):
        it = demo.frames()
        start = time.perf_counter()
        for _ in itertools.islice(it, 20000):
            pass
        runs.append((time.perf_counter() - start) / 20000)
    assert min(runs) < 3e-6, runs


def test_seed_action_subset_and_rate_are_honoured():
    a = DemoOperator(profile=3, seed=4, rate_hz=30.0, actions=["elbow-flexion-30@forward", "pronation-40@forward"])
    b = DemoOperator(profile=3, seed=4, rate_hz=30.0, actions=["elbow-flexion-30@forward", "pronation-40@forward"])
    fa = np.array([f[1] for f in itertools.islice(a.frames(), 200)])
    fb = np.array([f[1] for f in itertools.islice(b.frames(), 200)])
    np.testing.assert_array_equal(fa, fb)
    assert a.frame_count == pytest.approx(a.duration_s * 30.0, rel=0.03)
    with pytest.raises(KeyError, match="unknown action"):
        DemoOperator(actions=["wave"])
    with pytest.raises(ValueError, match="rate_hz"):
        DemoOperator(rate_hz=0.0)
