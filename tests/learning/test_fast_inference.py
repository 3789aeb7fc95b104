"""The hot-path pipeline computes the eager torch model's function within 1e-5 rad, in (-pi, pi]."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.core.paths import models_dir
from app.learning.bundle import load_bundle, load_bundle_bytes, new_bundle, to_bytes
from app.learning.fast_inference import FastPipeline, TorchPipeline
from app.learning.features import human_features
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.vae import GRUVAE, VAEConfig
from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG
from tests.learning.synthetic import operator_pairs

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def untrained():
    """Untrained networks with the scaling buffers of real data (what the folding must get right)."""
    torch.manual_seed(1)
    p = operator_pairs(2000)
    vae = GRUVAE(VAEConfig())
    vae.set_feature_stats(torch.from_numpy(p["windows"]))
    with torch.no_grad():
        z = vae.encode(torch.from_numpy(p["windows"]))[0]
    x = torch.from_numpy(human_features(p["angles"]).astype(np.float32))
    mapper, base = LatentMapper(MapperConfig()), DirectBaseline()
    mapper.set_stats(x, z)
    base.set_stats(x, torch.from_numpy(p["windows"][:, 0]))
    return load_bundle_bytes(to_bytes(new_bundle(vae, mapper, base)))


@pytest.fixture(scope="module")
def bundle():
    """Briefly trained VAE, mapper and baseline: decoded (cos, sin) pairs near the unit circle, as in use
    (an untrained baseline can output vectors of length 0.02, where float32 atan2 itself is off by 5e-5)."""
    from app.learning.training.mapper import MapperTraining, train_baseline, train_mapper
    from app.learning.training.vae import VAETraining, train_vae

    torch.manual_seed(2)
    p = operator_pairs(3000, seed=4)
    vae, _ = train_vae((p["windows"], p["split"]), training=VAETraining(steps=300, batch=256, eval_every=300),
                       progress=False)
    t = MapperTraining(eval_every=1000)
    mapper, _ = train_mapper(p, vae, steps=300, training=t, progress=False)
    base, _ = train_baseline(p, steps=300, training=t, progress=False)
    return load_bundle_bytes(to_bytes(new_bundle(vae, mapper, base)))


@pytest.mark.parametrize("use_baseline", [False, True])
def test_fast_path_is_the_exact_function_of_the_weights(untrained, use_baseline):
    """Against a float64 copy of the torch modules the folded numpy path agrees to rounding (1e-9 rad)."""
    fast = FastPipeline(untrained, use_baseline=use_baseline)
    exact = TorchPipeline(untrained, use_baseline=use_baseline, double=True)
    a = _inputs(20000, seed=3)
    assert _wrapped_diff(fast.batch(a), exact.batch(a)).max() < 1e-9
    single = np.stack([fast(row) for row in a[:2000]])
    assert _wrapped_diff(single, exact.batch(a[:2000])).max() < 1e-9


def _wrapped_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * (a - b))))


def _inputs(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(PLAUSIBLE_LOW_DEG, PLAUSIBLE_HIGH_DEG, size=(n, 12))


def test_fast_equals_torch_on_many_random_frames(bundle):
    """Random frames around the operator's data (pairs + 10 deg noise): mapper + decoder within 1e-5 rad of
    float32 torch. Where float32 torch itself is more than ~1e-5 from the exact (float64) value - a handful of
    joint values in 140,000, at large activations - the fast path gives the exact value, so the gap there is
    torch's rounding, bounded by it. (The direct baseline, not the hot path, is held to float64 torch below.)"""
    fast, ref, exact = FastPipeline(bundle), TorchPipeline(bundle), TorchPipeline(bundle, double=True)
    rng = np.random.default_rng(0)
    base = operator_pairs(3000, seed=4)["angles"]
    a = base[rng.integers(0, len(base), 20000)] + rng.normal(0.0, 10.0, size=(20000, 12))
    expected, q64 = ref.batch(a), exact.batch(a)
    assert expected.shape == (20000, 7)
    q = fast.batch(a)
    gap, torch_own = _wrapped_diff(q, expected), _wrapped_diff(q64, expected)
    assert np.all((gap < 1e-5) | (gap <= torch_own + 1e-9))
    assert (gap >= 1e-5).mean() < 1e-4
    single = np.stack([fast(row) for row in a[:3000]])
    assert _wrapped_diff(single, q[:3000]).max() < 1e-12
    assert np.all(single > -np.pi) and np.all(single <= np.pi)
    assert np.allclose(ref(a[0]), expected[0])


@pytest.mark.parametrize("use_baseline", [False, True])
def test_over_the_whole_plausible_range_any_gap_to_torch_is_torch_float32_rounding(bundle, use_baseline):
    """Where float32 torch is itself imprecise (the baseline's near-origin cos/sin pairs) the fast path gives the
    float64 value, never further from torch than torch is from float64."""
    fast = FastPipeline(bundle, use_baseline=use_baseline)
    t32 = TorchPipeline(bundle, use_baseline=use_baseline)
    t64 = TorchPipeline(bundle, use_baseline=use_baseline, double=True)
    a = _inputs(20000)
    q, q32, q64 = fast.batch(a), t32.batch(a), t64.batch(a)
    assert _wrapped_diff(q, q64).max() < 1e-9
    assert np.all(_wrapped_diff(q, q32) <= _wrapped_diff(q64, q32) + 1e-9)
    if not use_baseline:  # the VAE decoder keeps its outputs near the unit circle: 1e-5 holds everywhere
        assert _wrapped_diff(q, q32).max() < 1e-5


def test_shipped_default_bundle_fast_path_matches_torch():
    """Uniform random plausible frames (many far from any operator's data): the float64 value everywhere, so
    never further from float32 torch than float32 torch is from float64. Measured: 8 of 140,000 joint values
    differ from float32 torch by more than 1e-5 (at most 4.9e-5), all at extreme inputs where float32 torch
    itself is that far off (one decoded pair of length 0.04); on profile-1-like frames (pairs + 5 deg noise)
    the largest difference is 4.8e-6."""
    path = models_dir() / "default.safetensors"
    assert path.is_file(), f"{path} is tracked: it must be there"
    b = load_bundle(path)
    a = _inputs(20000, seed=7)
    fast, t32, t64 = FastPipeline(b), TorchPipeline(b), TorchPipeline(b, double=True)
    q, q32, q64 = fast.batch(a), t32.batch(a), t64.batch(a)
    single = np.stack([fast(row) for row in a[:2000]])
    assert _wrapped_diff(single, q[:2000]).max() < 1e-12
    assert _wrapped_diff(q, q64).max() < 1e-9
    assert np.all(_wrapped_diff(q, q32) <= _wrapped_diff(q64, q32) + 1e-9)
    assert (_wrapped_diff(q, q32) > 1e-5).mean() < 1e-4
    exact = TorchPipeline(b, use_baseline=True, double=True)
    assert _wrapped_diff(FastPipeline(b, use_baseline=True).batch(a), exact.batch(a)).max() < 1e-9


def test_single_frame_result_is_a_fresh_array(bundle):
    fast = FastPipeline(bundle)
    a, b = _inputs(2)
    qa = fast(a)
    qa_copy = qa.copy()
    fast(b)
    assert np.array_equal(qa, qa_copy)


def test_wrong_shapes_are_refused(bundle):
    fast = FastPipeline(bundle)
    with pytest.raises(ValueError, match=r"\(12,\) operator angles"):
        fast(np.zeros(11))
    with pytest.raises(ValueError, match=r"\(N, 12\)"):
        fast.batch(np.zeros((3, 13)))
    with pytest.raises(ValueError, match="has no mapper"):
        FastPipeline(load_bundle_bytes(to_bytes(new_bundle(GRUVAE(VAEConfig())))))


@pytest.mark.parametrize("use_baseline", [False, True])
def test_compiled_kernel_equals_its_python_source(untrained, use_baseline):
    """The numba kernel and the same source run by the interpreter give the same numbers (to the last bits
    that libm's tanh/exp may differ in), so the kernel's code is the specification one can read and step."""
    from app.core.jit import interpreted
    from app.learning.folded import _pipeline_kernel

    fast = FastPipeline(untrained, use_baseline=use_baseline)
    py = interpreted(_pipeline_kernel)
    for a in _inputs(200, seed=9):
        compiled = fast(a)
        source = py(a, fast._params, fast._layout, fast._ln_alpha, fast._low, fast._high)
        assert np.abs(compiled - source).max() < 1e-13


def test_single_frame_input_checks(untrained):
    fast = FastPipeline(untrained)
    assert fast([0] * 12).shape == (7,)  # lists and ints are converted
    with pytest.raises(ValueError, match=r"\(12,\)"):
        fast(np.zeros(11))
    a = np.zeros(24)[::2]  # a non-contiguous view is copied, not misread
    assert np.array_equal(fast(a), fast(np.zeros(12)))
