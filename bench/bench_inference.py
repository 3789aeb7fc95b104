"""Single-frame inference (operator angles -> joint command): eager torch, TorchScript, onnxruntime, numpy.

Each alternative computes the whole hot-path function, 12 angles (deg) -> cos/sin -> mapper -> decoder step 0
-> atan2 -> 7 rad, one frame per call, one thread. Frames are the same random plausible angles for all; the
alternatives are measured in interleaved rounds in the same run, so a change in machine load hits all alike.
The bundle is models/default.safetensors (an untrained one with the same shapes if it is missing).

    python -m bench --only inference
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import numpy as np
import torch

from app.core.paths import models_dir
from app.learning.bundle import ModelBundle, load_bundle, new_bundle
from app.learning.fast_inference import N_ANGLES, SELU_ALPHA, FastPipeline, TorchPipeline
from app.learning.features import human_features
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.vae import GRUVAE, VAEConfig, features_to_angles
from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG

FAST = "numba kernel, FastPipeline (float64, folded; the service's)"
NUMPY = "numpy, precomputed (float64, folded; the previous hot path)"
COLD_GAP_S = 0.005


class _Whole(torch.nn.Module):
    """The function as one module, for tracing (TorchScript, ONNX): (1, 24) features -> (1, 7) rad."""

    def __init__(self, bundle: ModelBundle) -> None:
        super().__init__()
        self.mapper, self.vae = bundle.mapper, bundle.vae

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return features_to_angles(self.vae.decode(self.mapper(x))[:, 0])


class NumpyFolded:
    """The previous hot path, kept here as an alternative: the same folded weights as `FastPipeline`, applied
    with about 30 small numpy calls on preallocated buffers (each layer's bias rides in its product through a
    constant 1 in the input buffer)."""

    def __init__(self, fast: FastPipeline) -> None:
        self._hidden, self._gru, self._out, self._hdim = fast._hidden, fast._gru, fast._out, fast._hdim
        self._build()

    def _build(self) -> None:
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


def _bundle() -> tuple[ModelBundle, str]:
    path = models_dir() / "default.safetensors"
    if path.exists():
        b = load_bundle(path)
        return b, f"`models/default.safetensors` (bundle {b.id})"
    return new_bundle(GRUVAE(VAEConfig()), LatentMapper(MapperConfig()), DirectBaseline()), "an untrained bundle"


def _alternatives(bundle: ModelBundle) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    eager = TorchPipeline(bundle)
    whole = _Whole(bundle).eval()
    example = torch.zeros(1, 24)
    with torch.no_grad():
        scripted = torch.jit.optimize_for_inference(torch.jit.trace(whole, example))

    def torchscript(a: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(human_features(a).astype(np.float32)[None])
        with torch.inference_mode():
            return scripted(x)[0].double().numpy()

    alts = {"eager torch (TorchPipeline)": eager, "TorchScript (traced, optimize_for_inference)": torchscript}
    try:
        import io

        import onnxruntime as ort

        buf = io.BytesIO()
        torch.onnx.export(whole, (example,), buf, input_names=["x"], output_names=["q"], dynamo=False)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        sess = ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])

        def onnx(a: np.ndarray) -> np.ndarray:
            x = human_features(a).astype(np.float32)[None]
            return sess.run(None, {"x": x})[0][0].astype(np.float64)

        alts["onnxruntime 1 thread"] = onnx
    except Exception as exc:  # not installed, or export failed: say so in the table
        alts[f"onnxruntime (unavailable: {type(exc).__name__})"] = None  # type: ignore[assignment]
    fast = FastPipeline(bundle)
    alts[NUMPY] = NumpyFolded(fast)
    alts[FAST] = fast
    return alts


def _wrapped(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(np.angle(np.exp(1j * (a - b)))).max())


def run(quick: bool = False) -> str:
    torch.set_num_threads(1)
    load_before = os.getloadavg()[0]
    bundle, source = _bundle()
    alts = _alternatives(bundle)
    rng = np.random.default_rng(0)
    frames = rng.uniform(PLAUSIBLE_LOW_DEG, PLAUSIBLE_HIGH_DEG, size=(2000 if quick else 6000, 12))
    reference = TorchPipeline(bundle).batch(frames)
    exact = TorchPipeline(bundle, double=True).batch(frames)
    rounds = 4 if quick else 12
    per_round = len(frames) // rounds
    times: dict[str, list[float]] = {k: [] for k, f in alts.items() if f is not None}
    cpu: dict[str, list[float]] = {k: [] for k in times}
    errors: dict[str, tuple[float, float]] = {}
    for name, f in alts.items():  # warm-up and correctness
        if f is not None:
            for a in frames[:200]:
                f(a)
            q = np.stack([f(a) for a in frames[:1000]])
            errors[name] = (_wrapped(q, reference[:1000]), _wrapped(q, exact[:1000]))
    for r in range(rounds):
        chunk = frames[r * per_round:(r + 1) * per_round]
        for name in times:
            f = alts[name]
            clock, thread_clock = time.perf_counter_ns, time.thread_time_ns
            out, out_cpu = times[name], cpu[name]
            for a in chunk:
                c0 = thread_clock()
                t0 = clock()
                f(a)
                t1 = clock()
                out_cpu.append((thread_clock() - c0) / 1000.0)
                out.append((t1 - t0) / 1000.0)
    # Cold: the service's situation at 200 Hz, where the process idles ~5 ms between frames and each frame
    # starts from caches that other work has evicted. One call after each 5 ms sleep, alternatives interleaved.
    cold: dict[str, list[float]] = {k: [] for k in times}
    cold_frames = frames[: (60 if quick else 300)]
    for a in cold_frames:
        for name in cold:
            time.sleep(COLD_GAP_S)
            t0 = time.perf_counter_ns()
            alts[name](a)
            cold[name].append((time.perf_counter_ns() - t0) / 1000.0)
    rows = []
    for name, f in alts.items():
        if f is None:
            rows.append(f"| {name} | - | - | - | - | - | - | - | - |")
            continue
        t, c = np.array(times[name]), np.array(cpu[name])
        e32, e64 = errors[name]
        k = np.array(cold[name])
        rows.append(f"| {name} | {np.median(t):.1f} | {np.percentile(t, 99):.1f} | {t.max():.0f} | "
                    f"{np.percentile(c, 99):.1f} | {np.median(k):.1f} | {np.percentile(k, 99):.1f} | "
                    f"{e32:.1e} | {e64:.1e} |")
    load = f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after"
    fast = np.array(times[FAST])
    fast_cpu = np.array(cpu[FAST])
    fast_cold = np.array(cold[FAST])
    numpy_cold = np.array(cold[NUMPY])
    p99, p99_cpu = np.percentile(fast, 99), np.percentile(fast_cpu, 99)
    verdict = "met" if p99 <= 50.0 else f"MISSED by {p99 - 50:.1f} us"
    verdict_cpu = "met" if p99_cpu <= 50.0 else f"missed by {p99_cpu - 50:.1f} us"
    n = len(fast)
    return f"""## Single-frame inference (mapper + decoder, hot path)

Command: `python -m bench --only inference`. Bundle: {source}. {n} frames per alternative (uniform random
plausible operator angles), one call per frame, one thread (`torch.set_num_threads(1)`, onnxruntime with one
intra-op thread), measured in {rounds} interleaved rounds in the same run. Each call is the whole function:
12 angles (deg) -> cos/sin -> mapper -> decoder step 0 -> atan2 -> 7 rad. "Cold" columns: {len(cold_frames)}
calls per alternative, each after a {COLD_GAP_S * 1000:.0f} ms sleep (alternatives interleaved): the service's
situation at 200 Hz, where each frame starts from caches that other work evicted while the process idled.
"max err" is the largest wrapped difference (rad) on 1,000 of the frames from eager float32 torch (batched) and
from a float64 copy of the torch modules (the exact function). 1-minute load average of this 2-core machine
(shared with other work): {load}; wall-clock p99 and max are mostly preemption when it is above 2, so the CPU
time the calling thread itself spent per frame (`time.thread_time_ns`) is given beside it.

| alternative | median (us) | p99 (us) | max (us) | p99 thread CPU time (us) | cold median (us) | cold p99 (us) | max err vs float32 torch | vs float64 |
|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Target: at most 50 us p99 per frame on one core: wall clock **{verdict}** (p99 {p99:.1f} us, median
{np.median(fast):.1f} us); the thread's own CPU time {verdict_cpu} (p99 {p99_cpu:.1f} us). Cold (after 5 ms
idle): median {np.median(fast_cold):.1f} us for the numba kernel against {np.median(numpy_cold):.1f} us for the
previous numpy path. Equality: the kernel is the float64 function to rounding; its difference from float32
torch is float32 torch's own rounding (eager torch single frames differ from batched torch by as much), see
tests/learning/test_fast_inference.py.

Why the numba kernel (`app/learning/fast_inference.py`) is what the service uses:
- The networks are tiny (about 7k multiply-adds), so every framework's cost is per-call dispatch and the code
  it touches, not arithmetic. Eager torch pays it per op (~25 ops, autograd bookkeeping, tensor allocation);
  TorchScript removes the Python between ops but keeps the interpreter and tensor allocation; onnxruntime has
  a fixed per-`run` overhead (input binding, output allocation).
- Both our paths compute less: only decoded step 0 (the command); with h0 = 0 each decoder GRU layer is one cell
  step whose hidden-hidden product is its bias; the mapper's last Linear and the decoder's first input
  projection are one matrix; all scalings, SELU's constants and the sigmoid's halves are folded into the
  weights at load.
- The precomputed numpy path still makes about 30 numpy calls per frame. Warm, each costs well under a
  microsecond; after the process idled (the cold columns) each one runs from evicted caches, and their sum is
  what the service paid per frame at 200 Hz. The kernel is one compiled call over one flat weight array
  (numba, compiled at import from an explicit signature, cached on disk, GIL released), so it touches a
  fraction of the code; `app/core/jit.py` says why, and the same source runs interpreted in the tests.
- float64 costs nothing measurable at these sizes and keeps the result within ~1e-12 rad of a float64 copy of
  the torch model. Over uniform random plausible frames (many far outside any operator's data) float32 torch
  itself strays up to ~1e-5 rad from that exact value at a few extreme inputs.
- onnxruntime stays out of the dependencies: it adds nothing the kernel lacks.
"""


if __name__ == "__main__":
    print(run(quick=True))
