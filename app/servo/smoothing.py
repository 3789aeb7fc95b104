"""The One Euro filter (Casiez, Roussel, Vogel, CHI 2012) for jittery IMU input: off by default.

An adaptive low-pass: at rest the cutoff is `min_cutoff` (smooth), moving fast it rises with the speed
(`beta`), so lag stays small during motion. Applied per angle to the operator's 12 angles before inference.
Per sample, with `dt` since the last one: the speed estimate is low-passed at `d_cutoff`,
`dx = a(d_cutoff) * (x - x_prev) / dt + (1 - a(d_cutoff)) * dx_prev`, then
`x = a(min_cutoff + beta |dx|) * x + (1 - a) * x_prev`, where `a(f) = 1 / (1 + 1 / (2 pi f dt))`.
A first sample, or one not later than the last, restarts the filter at that sample.

One compiled call per frame (it runs in the servo loop; see app/core/jit.py).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.jit import kernel


@kernel("float64[::1](float64[::1], float64[::1], float64[::1], float64, float64, float64, float64)")
def _one_euro_step(x: np.ndarray, x_prev: np.ndarray, dx_prev: np.ndarray, dt: float, min_cutoff: float,
                   beta: float, d_cutoff: float) -> np.ndarray:
    """One sample through the filter: updates `x_prev` and `dx_prev` in place, returns the output (new array)."""
    out = np.empty(x.shape[0])
    a_d = 1.0 / (1.0 + (1.0 / (2.0 * math.pi * d_cutoff)) / dt)
    for i in range(x.shape[0]):
        dx = a_d * ((x[i] - x_prev[i]) / dt) + (1.0 - a_d) * dx_prev[i]
        cutoff = min_cutoff + beta * abs(dx)
        a = 1.0 / (1.0 + (1.0 / (2.0 * math.pi * cutoff)) / dt)
        y = a * x[i] + (1.0 - a) * x_prev[i]
        dx_prev[i] = dx
        x_prev[i] = y
        out[i] = y
    return out


class OneEuroFilter:
    def __init__(self, min_cutoff: float = 1.5, beta: float = 0.05, d_cutoff: float = 1.0) -> None:
        for name, value in (("min_cutoff", min_cutoff), ("d_cutoff", d_cutoff)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"One Euro {name} must be a positive number of Hz, got {value}")
        if not (math.isfinite(beta) and beta >= 0):
            raise ValueError(f"One Euro beta must be >= 0, got {beta}")
        self.min_cutoff, self.beta, self.d_cutoff = float(min_cutoff), float(beta), float(d_cutoff)
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def reset(self) -> None:
        self._x = self._dx = self._t = None

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64)
        if self._x is None or self._t is None or t <= self._t or x.shape != self._x.shape:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), t
            return x.copy()
        dt = t - self._t
        self._t = t
        return _one_euro_step(x, self._x, self._dx, dt, self.min_cutoff, self.beta, self.d_cutoff)
