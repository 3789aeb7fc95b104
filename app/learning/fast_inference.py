"""Single-frame inference for the hot path: operator angles (deg) -> robot joint command (rad).

`TorchPipeline` is the reference: the bundle's eager modules, mapper -> decoder -> step 0 -> atan2. Each call
pays PyTorch's per-op dispatch, which dominates for these two tiny networks (the inference benchmark).

Both clamp each operator angle into the range the bundle was trained on before the mapper
(`app.learning.input_ranges`: past the edge the command saturates), and `out_of_range(angles)` names the angles
that were clamped and by how much.

`FastPipeline` computes the same function in one compiled call (`_pipeline_kernel`, numba, float64) over weights
folded at load into one flat array (the inference benchmark compares it side by side with eager torch,
TorchScript, onnxruntime and the precomputed-numpy version it replaced). What makes it short:

* Only decoded time step 0 is the command (see docs/learning.md), and the decoder GRUs start from h0 = 0, so each
  GRU layer is one cell step whose hidden-hidden product is just its bias: r = s(W_ir x + b_ir + b_hr),
  u = s(W_iz x + b_iz + b_hz), n = tanh(W_in x + b_in + r * b_hn), h = (1 - u) * n.
* Affine maps are folded at load: the mapper's input standardisation into its first layer, its output
  de-standardisation and last Linear into the decoder's first input projection (20 -> 84 in one product), the
  VAE's feature de-standardisation into the output Linear, and SELU's scale lambda into the next layer.
* The sigmoid is computed as 0.5 * (1 + tanh(x / 2)), the halves folded into the weights, so the r and u gates
  of a layer take one tanh over 56 values.
* float64 keeps the result within ~1e-7 rad of the float32 torch model (tests require 1e-5).
* One compiled call instead of ~30 small numpy calls: after the process idles between frames (200 Hz) each of
  those runs from cold caches (see app/core/jit.py), so the kernel's advantage is largest exactly there.

The kernel keeps no state between calls (it allocates its scratch and its result), so one instance may be called
from several threads; a model switch builds a new instance and swaps the reference.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from app.learning.bundle import ModelBundle, numpy_state
from app.learning.features import human_features
from app.learning.folded import GRU, MAX_WIDTH, N_ANGLES, OUT, SELU, FoldedPipeline, vector
from app.learning.input_ranges import InputRanges, of_metadata
from app.learning.mapper import LatentMapper
from app.learning.vae import GRUVAE, features_to_angles

SELU_LAMBDA = 1.0507009873554804934193349852946
SELU_ALPHA = 1.6732632423543772848170429916717


def _check(angles: np.ndarray, batch: bool) -> np.ndarray:
    a = np.asarray(angles, dtype=np.float64)
    if batch:
        if a.ndim != 2 or a.shape[1] != N_ANGLES:
            raise ValueError(f"expected (N, {N_ANGLES}) operator angles in degrees, got shape {a.shape}")
    elif a.shape != (N_ANGLES,):
        raise ValueError(f"expected ({N_ANGLES},) operator angles in degrees, got shape {a.shape}")
    return a


def _bounds(bundle: ModelBundle, ranges: InputRanges | None, clamp: bool) -> tuple[InputRanges, np.ndarray,
                                                                                      np.ndarray]:
    """(the ranges, the clamp's low and high): the bundle's ranges unless given; no clamp: +-inf."""
    r = ranges if ranges is not None else of_metadata(bundle.metadata)
    if clamp:
        return r, r.low.copy(), r.high.copy()
    return r, np.full(N_ANGLES, -np.inf), np.full(N_ANGLES, np.inf)


class TorchPipeline:
    """Eager PyTorch reference: clamp -> mapper (or baseline) -> decoder step 0 -> atan2, float32
    (`double=True`: a float64 copy, the exact reference that FastPipeline matches to ~1e-12). `ranges` replaces
    the bundle's input ranges; `clamp=False` feeds the angles to the networks as they are."""

    def __init__(self, bundle: ModelBundle, *, use_baseline: bool = False, double: bool = False,
                 ranges: InputRanges | None = None, clamp: bool = True) -> None:
        net = bundle.baseline if use_baseline else bundle.mapper
        if net is None:
            raise ValueError(f"bundle {bundle.id} has no {'baseline' if use_baseline else 'mapper'}")
        self.ranges, self._low, self._high = _bounds(bundle, ranges, clamp)
        self.dtype = torch.float64 if double else torch.float32
        self.vae: GRUVAE = (copy.deepcopy(bundle.vae).double() if double else bundle.vae).eval()
        self.net: LatentMapper = (copy.deepcopy(net).double() if double else net).eval()
        self.use_baseline = use_baseline

    @torch.no_grad()
    def batch(self, angles_deg: np.ndarray) -> np.ndarray:
        a = np.clip(_check(angles_deg, batch=True), self._low, self._high)
        x = torch.from_numpy(human_features(a)).to(self.dtype)  # (N, 24)
        if self.use_baseline:
            feats = self.net(x)  # (N, 14)
        else:
            feats = self.vae.decode(self.net(x))[:, 0]  # (N, 14): command step 0
        return features_to_angles(feats).double().numpy()

    def __call__(self, angles_deg: np.ndarray) -> np.ndarray:
        return self.batch(_check(angles_deg, batch=False)[None])[0]

    def out_of_range(self, angles_deg: np.ndarray) -> dict[str, float]:
        return self.ranges.out_of_range(vector(angles_deg))


def _selu_folded(layers: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Fold SELU's lambda and its constant -alpha into the following layer: selu(x) = lambda * (max(x, 0) +
    alpha * exp(min(x, 0)) - alpha), so the next layer sees s = max(x, 0) + exp(min(x, 0) + ln alpha)."""
    out = [layers[0]]
    for w, b in layers[1:]:
        w2 = w * SELU_LAMBDA
        out.append((w2, b - SELU_ALPHA * w2.sum(1)))
    return out


class FastPipeline(FoldedPipeline):
    """The folded float64 pipeline as one compiled call, same function as `TorchPipeline` (see the module
    docstring); `batch` is the numpy form for many frames at once. `ranges` and `clamp` as in `TorchPipeline`."""

    def __init__(self, bundle: ModelBundle, *, use_baseline: bool = False, ranges: InputRanges | None = None,
                 clamp: bool = True) -> None:
        net = bundle.baseline if use_baseline else bundle.mapper
        if net is None:
            raise ValueError(f"bundle {bundle.id} has no {'baseline' if use_baseline else 'mapper'}")
        self.use_baseline = use_baseline
        input_ranges, low, high = _bounds(bundle, ranges, clamp)
        s = numpy_state(net)
        lin = [i for i, m in enumerate(net.net) if isinstance(m, torch.nn.Linear)]
        layers = [(s[f"net.{i}.weight"], s[f"net.{i}.bias"]) for i in lin]
        # input standardisation into layer 1
        w, b = layers[0]
        layers[0] = (w / s["in_std"], b - w @ (s["in_mean"] / s["in_std"]))
        # output de-standardisation into the last layer
        w, b = layers[-1]
        layers[-1] = (w * s["out_std"][:, None], b * s["out_std"] + s["out_mean"])
        layers = _selu_folded(layers)
        self._hidden = layers[:-1]  # each followed by SELU
        w_last, b_last = layers[-1]

        if use_baseline:
            self._gru: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
            self._out = (w_last, b_last + 0.0)
        else:
            v = numpy_state(bundle.vae)
            c = bundle.vae.config
            hdim = c.hidden
            self._gru = []
            for layer in range(c.layers):
                w_ih, b_ih = v[f"decoder.weight_ih_l{layer}"], v[f"decoder.bias_ih_l{layer}"]
                b_hh = v[f"decoder.bias_hh_l{layer}"]
                if layer == 0:  # fuse the mapper's last Linear: z = w_last h + b_last
                    w_ih, b_ih = w_ih @ w_last, w_ih @ b_last + b_ih
                else:  # the previous layer hands over 2h (see below)
                    w_ih = w_ih * 0.5
                bias = b_ih.copy()
                bias[:2 * hdim] += b_hh[:2 * hdim]  # r, u gates: h = 0 so W_hh h + b_hh = b_hh
                w_ih, bias = w_ih.copy(), bias
                w_ih[:2 * hdim] *= 0.5  # sigmoid(x) = 0.5 (1 + tanh(x / 2))
                bias[:2 * hdim] *= 0.5
                b_hn = b_hh[2 * hdim:]
                # n = tanh(g_n + r * b_hn) with r = 0.5 (1 + t_r): tanh(g_n + 0.5 b_hn + 0.5 b_hn t_r)
                bias[2 * hdim:] += 0.5 * b_hn
                self._gru.append((w_ih, bias, 0.5 * b_hn))
            w_o, b_o = v["to_features.weight"], v["to_features.bias"]
            w_o = w_o * v["feature_std"][:, None] * 0.5  # h handed over as 2h
            b_o = b_o * v["feature_std"] + v["feature_mean"]
            self._out = (np.ascontiguousarray(w_o), b_o + 0.0)  # + 0.0: no -0.0 bias, so atan2 never gives -pi
        self._hdim = self._gru[0][2].shape[0] if self._gru else 0
        super().__init__(*self._pack(), math.log(SELU_ALPHA), low, high, input_ranges)

    def folded(self) -> FoldedPipeline:
        """The same function as a plain `FoldedPipeline` (numpy arrays only, no torch: for the servo's process)."""
        return FoldedPipeline(self._params, self._layout, self._ln_alpha, self._low, self._high, self.ranges)

    def _pack(self) -> tuple[np.ndarray, np.ndarray]:
        """Every folded layer in one flat float64 array, described by rows of (kind, rows, cols, offset):
        kind 0 = affine + SELU, 1 = GRU step from h0 = 0 (weights, bias, then the r * b_hn term), 2 = the
        output affine + atan2 over (cos, sin) pairs. The kernel walks them in order."""
        parts: list[np.ndarray] = []
        layout: list[tuple[int, int, int, int]] = []
        offset = 0

        def add(kind: int, w: np.ndarray, b: np.ndarray, extra: np.ndarray | None = None) -> None:
            nonlocal offset
            rows, cols = w.shape
            layout.append((kind, rows, cols, offset))
            parts.extend([np.ascontiguousarray(w, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64)])
            offset += rows * cols + rows
            if extra is not None:
                parts.append(np.asarray(extra, dtype=np.float64))
                offset += extra.shape[0]

        for w, b in self._hidden:
            add(SELU, w, b)
        for w, b, c in self._gru:
            add(GRU, w, b, c)
        add(OUT, *self._out)
        if max(max(r, c) for _, r, c, _ in layout) > MAX_WIDTH:
            raise ValueError(f"a layer is wider than the kernel's {MAX_WIDTH} values")
        return np.concatenate(parts), np.array(layout, dtype=np.int64)

    def batch(self, angles_deg: np.ndarray) -> np.ndarray:
        """(N, 12) degrees -> (N, 7) radians in (-pi, pi]."""
        a = np.clip(_check(angles_deg, batch=True), self._low, self._high)
        r = np.deg2rad(a)
        x = np.concatenate([np.cos(r), np.sin(r)], axis=1)  # (N, 24)
        for w, b in self._hidden:
            h = x @ w.T + b
            x = np.maximum(h, 0.0) + np.exp(np.minimum(h, 0.0) + self._ln_alpha)
        hd = self._hdim
        for w, b, c in self._gru:
            g = x @ w.T + b  # (N, 3 hidden)
            ru = np.tanh(g[:, :2 * hd])
            n = np.tanh(g[:, 2 * hd:] + ru[:, :hd] * c)
            x = (1.0 - ru[:, hd:]) * n
        w, b = self._out
        f = x @ w.T + b
        n7 = f.shape[1] // 2
        return np.arctan2(f[:, n7:], f[:, :n7])
