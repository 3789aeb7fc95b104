"""The One Euro filter: the published law (checked against a plain numpy transcription), less jitter at rest,
little lag in motion, and a restart when time does not advance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.jit import interpreted
from app.servo.smoothing import OneEuroFilter, _one_euro_step


def _reference(xs: np.ndarray, ts: np.ndarray, min_cutoff: float, beta: float, d_cutoff: float) -> np.ndarray:
    """Casiez et al.'s algorithm in numpy, sample by sample."""
    def alpha(cutoff, dt):
        return 1.0 / (1.0 + (1.0 / (2 * np.pi * cutoff)) / dt)

    out = [xs[0].copy()]
    x_prev, dx_prev = xs[0].copy(), np.zeros_like(xs[0])
    for x, t, t_prev in zip(xs[1:], ts[1:], ts[:-1], strict=True):
        dt = t - t_prev
        dx = alpha(d_cutoff, dt) * ((x - x_prev) / dt) + (1 - alpha(d_cutoff, dt)) * dx_prev
        a = alpha(min_cutoff + beta * np.abs(dx), dt)
        x_prev, dx_prev = a * x + (1 - a) * x_prev, dx
        out.append(x_prev.copy())
    return np.array(out)


def test_matches_the_published_law():
    rng = np.random.default_rng(0)
    ts = np.cumsum(rng.uniform(0.002, 0.02, 500))
    xs = np.cumsum(rng.normal(0, 2.0, (500, 12)), axis=0)
    f = OneEuroFilter(1.5, 0.05, 1.0)
    got = np.array([f(x, t) for x, t in zip(xs, ts, strict=True)])
    assert np.abs(got - _reference(xs, ts, 1.5, 0.05, 1.0)).max() < 1e-9


def test_compiled_equals_interpreted():
    rng = np.random.default_rng(1)
    a_state = [rng.normal(size=12), rng.normal(size=12)]
    b_state = [s.copy() for s in a_state]
    x = rng.normal(size=12)
    got = _one_euro_step(x, *a_state, 0.005, 1.5, 0.05, 1.0)
    want = interpreted(_one_euro_step)(x, *b_state, 0.005, 1.5, 0.05, 1.0)
    assert got.tolist() == want.tolist()
    assert all(a.tolist() == b.tolist() for a, b in zip(a_state, b_state, strict=True))


def test_jitter_at_rest_is_reduced_and_motion_is_followed():
    rng = np.random.default_rng(2)
    ts = np.arange(2000) / 200.0
    still = 30.0 + rng.normal(0, 1.0, (2000, 12))  # 1 deg of sensor noise around a still arm
    f = OneEuroFilter(1.5, 0.05)
    out = np.array([f(x, t) for x, t in zip(still, ts, strict=True)])
    assert out[200:].std() < 0.3 * still[200:].std()
    ramp = 60.0 * ts[:, None] * np.ones(12)  # 60 deg/s: a quick arm motion
    f = OneEuroFilter(1.5, 0.5)
    out = np.array([f(x, t) for x, t in zip(ramp, ts, strict=True)])
    lag_s = np.median((ramp[400:] - out[400:]) / 60.0)
    assert 0.0 < lag_s < 0.01  # 3 ms here; a plain 1.5 Hz low-pass (beta 0) lags 106 ms


def test_restarts_when_time_does_not_advance_and_returns_copies():
    f = OneEuroFilter()
    first = np.full(12, 10.0)
    out = f(first, 1.0)
    assert out.tolist() == first.tolist() and out is not first
    assert f(np.full(12, 20.0), 1.5)[0] < 20.0  # smoothed
    assert f(np.full(12, 50.0), 1.5).tolist() == [50.0] * 12  # same time: restart at the sample
    f.reset()
    assert f(np.full(12, -5.0), 0.1).tolist() == [-5.0] * 12


@pytest.mark.parametrize("kwargs", [{"min_cutoff": 0.0}, {"min_cutoff": math.nan}, {"beta": -1.0},
                                    {"d_cutoff": -2.0}])
def test_rejects_nonsense_parameters(kwargs):
    with pytest.raises(ValueError):
        OneEuroFilter(**kwargs)
