"""Single-frame inference for the hot path: operator angles (deg) -> robot joint command (rad).

`TorchPipeline` is the reference: the bundle's eager modules, mapper -> decoder -> step 0 -> atan2. Each call
pays PyTorch's per-op dispatch (about 235 us median measured on this machine for these two tiny networks).

`FastPipeline` computes the same function with a dozen small float64 numpy operations on preallocated buffers
(bench/bench_inference.py compares it with eager torch and TorchScript side by side). What makes it short:

* Only decoded time step 0 is the command (see docs/learning.md), and the decoder GRUs start from h0 = 0, so each
  GRU layer is one cell step whose hidden-hidden product is just its bias: r = s(W_ir x + b_ir + b_hr),
  u = s(W_iz x + b_iz + b_hz), n = tanh(W_in x + b_in + r * b_hn), h = (1 - u) * n.
* Affine maps are folded at load: the mapper's input standardisation into its first layer, its output
  de-standardisation and last Linear into the decoder's first input projection (20 -> 84 in one product), the
  VAE's feature de-standardisation into the output Linear, and SELU's scale lambda into the next layer.
* The sigmoid is computed as 0.5 * (1 + tanh(x / 2)), the halves folded into the weights, so the r and u gates
  of a layer take one tanh over 56 values.
* float64 keeps the result within ~1e-7 rad of the float32 torch model (tests require 1e-5).

A FastPipeline instance reuses its buffers, so one instance must not be called from two threads at once (the
service's control loop owns one; a model switch builds a new instance and swaps the reference).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from app.learning.bundle import ModelBundle, numpy_state
from app.learning.features import human_features
from app.learning.mapper import LatentMapper
from app.learning.vae import GRUVAE, features_to_angles

SELU_LAMBDA = 1.0507009873554804934193349852946
SELU_ALPHA = 1.6732632423543772848170429916717
N_ANGLES = 12


def _check(angles: np.ndarray, batch: bool) -> np.ndarray:
    a = np.asarray(angles, dtype=np.float64)
    if batch:
        if a.ndim != 2 or a.shape[1] != N_ANGLES:
            raise ValueError(f"expected (N, {N_ANGLES}) operator angles in degrees, got shape {a.shape}")
    elif a.shape != (N_ANGLES,):
        raise ValueError(f"expected ({N_ANGLES},) operator angles in degrees, got shape {a.shape}")
    return a


class TorchPipeline:
    """Eager PyTorch reference: mapper (or baseline) -> decoder step 0 -> atan2, float32 (`double=True`: a
    float64 copy, the exact reference that FastPipeline matches to ~1e-12)."""

    def __init__(self, bundle: ModelBundle, *, use_baseline: bool = False, double: bool = False) -> None:
        net = bundle.baseline if use_baseline else bundle.mapper
        if net is None:
            raise ValueError(f"bundle {bundle.id} has no {'baseline' if use_baseline else 'mapper'}")
        self.dtype = torch.float64 if double else torch.float32
        self.vae: GRUVAE = (copy.deepcopy(bundle.vae).double() if double else bundle.vae).eval()
        self.net: LatentMapper = (copy.deepcopy(net).double() if double else net).eval()
        self.use_baseline = use_baseline

    @torch.no_grad()
    def batch(self, angles_deg: np.ndarray) -> np.ndarray:
        a = _check(angles_deg, batch=True)
        x = torch.from_numpy(human_features(a)).to(self.dtype)  # (N, 24)
        if self.use_baseline:
            feats = self.net(x)  # (N, 14)
        else:
            feats = self.vae.decode(self.net(x))[:, 0]  # (N, 14): command step 0
        return features_to_angles(feats).double().numpy()

    def __call__(self, angles_deg: np.ndarray) -> np.ndarray:
        return self.batch(_check(angles_deg, batch=False)[None])[0]


def _selu_folded(layers: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Fold SELU's lambda and its constant -alpha into the following layer: selu(x) = lambda * (max(x, 0) +
    alpha * exp(min(x, 0)) - alpha), so the next layer sees s = max(x, 0) + exp(min(x, 0) + ln alpha)."""
    out = [layers[0]]
    for w, b in layers[1:]:
        w2 = w * SELU_LAMBDA
        out.append((w2, b - SELU_ALPHA * w2.sum(1)))
    return out


class FastPipeline:
    """Precomputed float64 numpy pipeline, same function as `TorchPipeline` (see the module docstring)."""

    def __init__(self, bundle: ModelBundle, *, use_baseline: bool = False) -> None:
        net = bundle.baseline if use_baseline else bundle.mapper
        if net is None:
            raise ValueError(f"bundle {bundle.id} has no {'baseline' if use_baseline else 'mapper'}")
        self.use_baseline = use_baseline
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
        self._ln_alpha = math.log(SELU_ALPHA)
        self._build_single_frame()

    def _build_single_frame(self) -> None:
        """Augmented matrices and preallocated views for `__call__`: 31 numpy calls per frame, no allocation
        but the result.

        Each layer's input buffer ends with a constant 1 so its bias rides in the product. After a SELU layer
        the buffer holds [max(h, 0), exp(min(h, 0)), 1] and the next matrix is [W, alpha W, b'] (the SELU
        constant -alpha already folded into b'), so a SELU costs min, exp and max.
        """
        def aug(w: np.ndarray, b: np.ndarray, selu_input: bool) -> np.ndarray:
            if selu_input:
                w = np.concatenate([w, SELU_ALPHA * w], axis=1)
            return np.ascontiguousarray(np.concatenate([w, b[:, None]], axis=1))

        self._mats: list[np.ndarray] = []
        self._bufs: list[np.ndarray] = []  # input of each product, trailing 1
        x0 = np.ones(2 * N_ANGLES + 1)
        self._bufs.append(x0)
        self._in_cos, self._in_sin = x0[:N_ANGLES], x0[N_ANGLES:2 * N_ANGLES]
        self._rad = np.empty(N_ANGLES)
        self._selu_views: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (h, max part, exp part)
        for i, (w, b) in enumerate(self._hidden):
            self._mats.append(aug(w, b, selu_input=i > 0))
            k = w.shape[0]
            h = np.empty(k)
            nxt = np.ones(2 * k + 1)
            self._bufs.append(nxt)
            self._selu_views.append((h, nxt[:k], nxt[k:2 * k]))
        hd = self._hdim
        self._gru_views = []
        for j, (w, b, c) in enumerate(self._gru):
            self._mats.append(aug(w, b, selu_input=j == 0))
            g = np.empty(3 * hd)
            nxt = np.ones(hd + 1)
            self._bufs.append(nxt)
            self._gru_views.append((g, g[:2 * hd], g[:hd], g[hd:2 * hd], g[2 * hd:], c, np.empty(hd), nxt[:hd]))
        w, b = self._out
        self._out_mat = aug(w, b, selu_input=not self._gru)
        self._f = np.empty(w.shape[0])
        n7 = w.shape[0] // 2
        self._f_cos, self._f_sin = self._f[:n7], self._f[n7:]

    def __call__(self, angles_deg: np.ndarray) -> np.ndarray:
        """(12,) degrees -> (7,) radians in (-pi, pi]."""
        a = np.asarray(angles_deg, dtype=np.float64)
        if a.shape != (N_ANGLES,):
            raise ValueError(f"expected ({N_ANGLES},) operator angles in degrees, got shape {a.shape}")
        dot, minimum, maximum, exp, tanh, multiply = np.dot, np.minimum, np.maximum, np.exp, np.tanh, np.multiply
        r = multiply(a, math.pi / 180.0, self._rad)
        np.cos(r, self._in_cos)
        np.sin(r, self._in_sin)
        bufs, mats = self._bufs, self._mats
        for i, (h, pos, neg) in enumerate(self._selu_views):
            dot(mats[i], bufs[i], h)
            minimum(h, 0.0, out=neg)
            exp(neg, neg)
            maximum(h, 0.0, out=pos)
        k = len(self._selu_views)
        for j, (g, ru, t_r, t_u, g_n, c, n, out) in enumerate(self._gru_views):
            dot(mats[k + j], bufs[k + j], g)
            tanh(ru, ru)  # halved r and u gates: sigmoid = 0.5 (1 + tanh(x / 2))
            multiply(t_r, c, n)
            n += g_n
            tanh(n, n)
            np.subtract(1.0, t_u, t_u)
            multiply(t_u, n, out)  # 2 h; the 0.5 is folded into the next matrix
        dot(self._out_mat, bufs[-1], self._f)
        return np.arctan2(self._f_sin, self._f_cos)

    def batch(self, angles_deg: np.ndarray) -> np.ndarray:
        """(N, 12) degrees -> (N, 7) radians in (-pi, pi]."""
        a = _check(angles_deg, batch=True)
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
