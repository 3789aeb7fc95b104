"""The mapping's folded form: one flat float64 array of weights and one compiled call per frame, without torch.

`FoldedPipeline` is what the servo loop's process runs (it never imports torch): operator angles (deg) ->
robot joint command (rad), each angle clamped into the bundle's input range first, and `out_of_range` names
the angles that were clamped. `app.learning.fast_inference.FastPipeline` folds a bundle's networks into this
form (see its docstring for the folding); `FastPipeline.folded()` gives the plain, picklable copy.
"""

from __future__ import annotations

import math

import numpy as np

from app.core.jit import kernel
from app.learning.input_ranges import InputRanges, flag

N_ANGLES = 12


def vector(angles_deg: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(angles_deg, dtype=np.float64)
    if a.shape != (N_ANGLES,):
        raise ValueError(f"expected ({N_ANGLES},) operator angles in degrees, got shape {a.shape}")
    return a


#: the layer kinds of `FastPipeline._pack`'s layout
SELU, GRU, OUT = 0, 1, 2
MAX_WIDTH = 256  # values in a layer's input or output (the paper's widest is 84)


@kernel("float64[::1](float64[::1], float64[::1], float64[::1])")
def _excess_kernel(angles_deg: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Signed degrees beyond [low, high] per angle, (12,); an empty array when every angle is inside."""
    n = angles_deg.shape[0]
    if low.shape[0] != n or high.shape[0] != n:
        raise ValueError("wrong number of operator angles")
    inside = True
    for i in range(n):
        if angles_deg[i] < low[i] or angles_deg[i] > high[i]:
            inside = False
    if inside:
        return np.empty(0)
    out = np.zeros(n)
    for i in range(n):
        if angles_deg[i] > high[i]:
            out[i] = angles_deg[i] - high[i]
        elif angles_deg[i] < low[i]:
            out[i] = angles_deg[i] - low[i]
    return out


@kernel("float64[::1](float64[::1], float64[::1], int64[:, ::1], float64, float64[::1], float64[::1])")
def _pipeline_kernel(angles_deg: np.ndarray, params: np.ndarray, layout: np.ndarray, ln_alpha: float,
                     low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The folded network of `FastPipeline` for one frame (see `FastPipeline._pack` for the layout), each angle
    clamped into [low, high] first."""
    if 2 * angles_deg.shape[0] != layout[0, 2] or low.shape[0] != angles_deg.shape[0] \
            or high.shape[0] != angles_deg.shape[0]:
        raise ValueError("wrong number of operator angles")
    x = np.empty(MAX_WIDTH)  # the current layer's input
    y = np.empty(MAX_WIDTH)  # its affine output
    n_in = angles_deg.shape[0]
    for i in range(n_in):
        r = min(max(angles_deg[i], low[i]), high[i]) * (math.pi / 180.0)
        x[i] = math.cos(r)
        x[n_in + i] = math.sin(r)
    out = np.empty(0)
    for li in range(layout.shape[0]):
        kind, rows, cols, o = layout[li, 0], layout[li, 1], layout[li, 2], layout[li, 3]
        b = o + rows * cols
        for r in range(rows):
            acc = 0.0
            w = o + r * cols
            for c in range(cols):
                acc += params[w + c] * x[c]
            y[r] = acc + params[b + r]
        if kind == SELU:  # folded SELU: the next layer sees max(h, 0) + exp(min(h, 0) + ln alpha)
            for r in range(rows):
                h = y[r]
                x[r] = max(h, 0.0) + math.exp(min(h, 0.0) + ln_alpha)
        elif kind == GRU:  # halved r, u gates (sigmoid via tanh); hands over 2h, the 0.5 folded downstream
            hd = rows // 3
            c = b + rows
            for k in range(hd):
                t_r = math.tanh(y[k])
                t_u = math.tanh(y[hd + k])
                x[k] = (1.0 - t_u) * math.tanh(y[2 * hd + k] + t_r * params[c + k])
        else:  # (cos, sin) pairs -> angles
            half = rows // 2
            out = np.empty(half)
            for k in range(half):
                out[k] = math.atan2(y[half + k], y[k])
    return out


class FoldedPipeline:
    """The folded network as one compiled call. `params`, `layout`: the layers (see `FastPipeline._pack`);
    `low`, `high`: the clamp per angle (deg; +-inf: none); `ranges`: the bundle's input ranges, for
    `out_of_range`. Holds only numpy arrays: pickled to the servo loop's process as it is."""

    def __init__(self, params: np.ndarray, layout: np.ndarray, ln_alpha: float, low: np.ndarray, high: np.ndarray,
                 ranges: InputRanges) -> None:
        self._params = np.ascontiguousarray(params, dtype=np.float64)
        self._layout = np.ascontiguousarray(layout, dtype=np.int64)
        self._ln_alpha = float(ln_alpha)
        self._low = np.ascontiguousarray(low, dtype=np.float64)
        self._high = np.ascontiguousarray(high, dtype=np.float64)
        self.ranges = ranges
        self._range_low = np.ascontiguousarray(ranges.low, dtype=np.float64)
        self._range_high = np.ascontiguousarray(ranges.high, dtype=np.float64)

    def __call__(self, angles_deg: np.ndarray) -> np.ndarray:
        """(12,) degrees -> (7,) radians in (-pi, pi], a new array; one compiled call."""
        try:  # a contiguous float64 vector goes straight in (no checks in Python: see app/core/jit.py)
            return _pipeline_kernel(angles_deg, self._params, self._layout, self._ln_alpha, self._low, self._high)
        except (TypeError, ValueError):  # another type, dtype or layout (numba's dispatcher), or length
            a = vector(angles_deg)
            return _pipeline_kernel(a, self._params, self._layout, self._ln_alpha, self._low, self._high)

    def out_of_range(self, angles_deg: np.ndarray) -> dict[str, float]:
        """{angle name: signed degrees beyond the bundle's range} for the angles outside it, {} when none is
        (one compiled call; the dict is built only for a frame outside)."""
        try:
            e = _excess_kernel(angles_deg, self._range_low, self._range_high)
        except (TypeError, ValueError):
            e = _excess_kernel(vector(angles_deg), self._range_low, self._range_high)
        return flag(e) if e.shape[0] else {}
