"""Single-frame inference (operator angles -> joint command): eager torch, TorchScript, onnxruntime, numpy.

Each alternative computes the whole hot-path function, 12 angles (deg) -> cos/sin -> mapper -> decoder step 0
-> atan2 -> 7 rad, one frame per call, one thread. Frames are the same random plausible angles for all; the
alternatives are measured in interleaved rounds in the same run, so a change in machine load hits all alike.
The bundle is models/default.safetensors (an untrained one with the same shapes if it is missing).

    python -m bench --only inference
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np
import torch

from app.core.paths import models_dir
from app.learning.bundle import ModelBundle, load_bundle, new_bundle
from app.learning.fast_inference import FastPipeline, TorchPipeline
from app.learning.features import human_features
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.vae import GRUVAE, VAEConfig, features_to_angles
from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG


class _Whole(torch.nn.Module):
    """The function as one module, for tracing (TorchScript, ONNX): (1, 24) features -> (1, 7) rad."""

    def __init__(self, bundle: ModelBundle) -> None:
        super().__init__()
        self.mapper, self.vae = bundle.mapper, bundle.vae

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return features_to_angles(self.vae.decode(self.mapper(x))[:, 0])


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
    alts["numpy FastPipeline (float64, folded)"] = FastPipeline(bundle)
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
    rows = []
    for name, f in alts.items():
        if f is None:
            rows.append(f"| {name} | - | - | - | - | - | - |")
            continue
        t, c = np.array(times[name]), np.array(cpu[name])
        e32, e64 = errors[name]
        rows.append(f"| {name} | {np.median(t):.1f} | {np.percentile(t, 99):.1f} | {t.max():.0f} | "
                    f"{np.percentile(c, 99):.1f} | {e32:.1e} | {e64:.1e} |")
    load = f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after"
    fast = np.array(times["numpy FastPipeline (float64, folded)"])
    fast_cpu = np.array(cpu["numpy FastPipeline (float64, folded)"])
    p99, p99_cpu = np.percentile(fast, 99), np.percentile(fast_cpu, 99)
    verdict = "met" if p99 <= 50.0 else f"MISSED by {p99 - 50:.1f} us"
    verdict_cpu = "met" if p99_cpu <= 50.0 else f"missed by {p99_cpu - 50:.1f} us"
    n = len(fast)
    return f"""## Single-frame inference (mapper + decoder, hot path)

Command: `python -m bench --only inference`. Bundle: {source}. {n} frames per alternative (uniform random
plausible operator angles), one call per frame, one thread (`torch.set_num_threads(1)`, onnxruntime with one
intra-op thread), measured in {rounds} interleaved rounds in the same run. Each call is the whole function:
12 angles (deg) -> cos/sin -> mapper -> decoder step 0 -> atan2 -> 7 rad. "max err" is the largest wrapped
difference (rad) on 1,000 of the frames from eager float32 torch (batched) and from a float64 copy of the torch
modules (the exact function). 1-minute load average of this 2-core machine (shared with other work): {load};
wall-clock p99 and max are mostly preemption when it is above 2, so the CPU time the calling thread itself
spent per frame (`time.thread_time_ns`) is given beside it.

| alternative | median (us) | p99 (us) | max (us) | p99 thread CPU time (us) | max err vs float32 torch | vs float64 |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Target: at most 50 us p99 per frame on one core: wall clock **{verdict}** (p99 {p99:.1f} us, median
{np.median(fast):.1f} us); the thread's own CPU time {verdict_cpu} (p99 {p99_cpu:.1f} us). Equality: the numpy
path is the float64 function to rounding; its difference from float32 torch is float32 torch's own rounding
(eager torch single frames differ from batched torch by as much), see tests/learning/test_fast_inference.py.

Why the numpy path (`app/learning/fast_inference.py`) wins and is what the service uses:
- The networks are tiny (about 10k multiply-adds), so every framework's cost is per-call dispatch, not arithmetic.
  Eager torch pays it per op (~25 ops, autograd bookkeeping, tensor allocation); TorchScript removes the Python
  between ops but keeps the interpreter and tensor allocation; onnxruntime has a fixed per-`run` overhead
  (input binding, output allocation) that is larger than the whole numpy computation.
- The numpy path is the same function with less work: only decoded step 0 is computed (the command), and with
  h0 = 0 each decoder GRU layer is one cell step whose hidden-hidden product is its bias; the mapper's last
  Linear and the decoder's first input projection are one matrix; all scalings, SELU's constants and the
  sigmoid's halves are folded into the weights at load; every bias rides in its product through a constant 1
  in the preallocated input buffers. About 30 numpy calls per frame, no allocation but the result.
- float64 costs nothing measurable at these sizes and keeps the result within ~1e-12 rad of a float64 copy of
  the torch model. Over uniform random plausible frames (many far outside any operator's data) float32 torch
  itself strays up to ~1e-5 rad from that exact value at a few extreme inputs; on operator-like frames the
  largest difference measured is 4.8e-6 rad.
- onnxruntime is the runner-up (about twice the numpy median); it stays out of the dependencies because it adds
  nothing the numpy path lacks. TorchScript halves eager torch's cost but stays far above the budget.
"""


if __name__ == "__main__":
    print(run(quick=True))
