"""Inference clamps operator angles into the bundle's input ranges: the command saturates past the edge, inside
nothing changes, and `out_of_range` names each clamped angle with its excess in degrees."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.errors import BundleError
from app.learning import input_ranges as ir
from app.learning.bundle import load_bundle_bytes, new_bundle, to_bytes
from app.learning.fast_inference import FastPipeline, TorchPipeline
from app.learning.features import human_features
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.vae import GRUVAE, VAEConfig
from app.operator.angles import ANGLE_NAMES, PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG, index
from app.operator.model import robot_to_human
from app.robots import gen3
from tests.hypothesis_profiles import examples
from tests.learning.synthetic import operator_pairs

torch.set_num_threads(1)


def _bundle(ranges: ir.InputRanges | None):
    torch.manual_seed(1)
    p = operator_pairs(1000)
    vae = GRUVAE(VAEConfig())
    vae.set_feature_stats(torch.from_numpy(p["windows"]))
    with torch.no_grad():
        z = vae.encode(torch.from_numpy(p["windows"]))[0]
    x = torch.from_numpy(human_features(p["angles"]).astype(np.float32))
    mapper, base = LatentMapper(MapperConfig()), DirectBaseline()
    mapper.set_stats(x, z)
    base.set_stats(x, torch.from_numpy(p["windows"][:, 0]))
    return load_bundle_bytes(to_bytes(new_bundle(vae, mapper, base, input_ranges=ranges)))


RANGES = ir.from_angles(np.array([[-5.0] * 12, [40.0] * 12]) + np.arange(12), source="test")


@pytest.fixture(scope="module")
def ranged():
    return _bundle(RANGES)


@pytest.fixture(scope="module")
def fast(ranged):
    return FastPipeline(ranged)


@pytest.fixture(scope="module")
def raw(ranged):
    return FastPipeline(ranged, clamp=False)


def test_ranges_round_trip_through_the_bundle_and_are_part_of_its_id(ranged):
    r = ir.of_metadata(ranged.metadata)
    assert np.allclose(r.low, RANGES.low) and np.allclose(r.high, RANGES.high) and r.source == "test"
    other = _bundle(ir.from_angles(np.array([[-6.0] * 12, [40.0] * 12])))
    assert other.id != ranged.id  # same weights, other ranges: another model


def test_a_bundle_without_ranges_uses_the_comfortable_ones():
    b = _bundle(None)
    r = FastPipeline(b).ranges
    c = ir.comfortable()
    assert np.array_equal(r.low, c.low) and np.array_equal(r.high, c.high)


def test_comfortable_ranges_hold_the_nominal_image_of_the_training_ranges_with_the_margin():
    lo, hi = np.array(gen3.TRAINING_RANGES_DEG).T
    q = np.random.default_rng(0).uniform(lo, hi, size=(20000, 7))
    h = robot_to_human(np.deg2rad(q))
    c = ir.comfortable(margin_deg=0.0)
    assert np.all(h >= c.low - 1e-6) and np.all(h <= c.high + 1e-6)
    assert np.all(h.min(0) - c.low < 2.0) and np.all(c.high - h.max(0) < 2.0)  # tight: no wider than needed
    e = index("jRightElbow_z")
    assert (c.low[e], c.high[e]) == pytest.approx((0.0, 60.0))  # elbow flexion 0..60 (docs/operator_model.md)
    wide = ir.comfortable()
    assert np.allclose(wide.low, c.low - ir.COMFORTABLE_MARGIN_DEG)


def test_damaged_ranges_metadata_is_refused_on_load(ranged):
    for bad in ({"deg": {"jRightElbow_z": [0, 1]}}, {"deg": {n: [1.0, 0.0] for n in ANGLE_NAMES}},
                {"deg": {n: ["a", 1] for n in ANGLE_NAMES}}, [1, 2]):
        b = _bundle(None)
        b.metadata["input_ranges"] = bad
        with pytest.raises(BundleError, match="input_ranges"):
            load_bundle_bytes(to_bytes(b))


def test_a_frame_beyond_the_range_is_flagged_with_its_angle_and_amount(ranged, fast):
    a = (RANGES.low + RANGES.high) / 2
    assert fast.out_of_range(a) == {}
    e = index("jRightElbow_z")
    w = index("jRightWrist_z")
    a[e] = RANGES.high[e] + 12.5
    a[w] = RANGES.low[w] - 3.25
    assert fast.out_of_range(a) == {"jRightElbow_z": 12.5, "jRightWrist_z": -3.25}
    assert TorchPipeline(ranged).out_of_range(a) == fast.out_of_range(a)
    assert fast.out_of_range(list(a)) == fast.out_of_range(a)  # lists are converted


@settings(max_examples=examples(150), deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12), st.integers(0, 11),
       st.floats(0.01, 60.0), st.booleans())
def test_output_is_constant_beyond_the_edge_and_unchanged_inside(fast, raw, u, i, beyond, above):
    """Property: moving one angle past its edge by any amount gives exactly the command at the edge, and the
    flag says that angle with that amount; a frame inside gives what the unclamped networks give."""
    mid, half = (RANGES.low + RANGES.high) / 2, (RANGES.high - RANGES.low) / 2
    inside = mid + 0.999 * half * np.array(u)
    assert np.array_equal(fast(inside), raw(inside))
    assert fast.out_of_range(inside) == {}
    edge = inside.copy()
    edge[i] = RANGES.high[i] if above else RANGES.low[i]
    past = edge.copy()
    past[i] += beyond if above else -beyond
    past = np.clip(past, PLAUSIBLE_LOW_DEG, PLAUSIBLE_HIGH_DEG)
    assert np.array_equal(fast(past), fast(edge))
    flagged = fast.out_of_range(past)
    if past[i] != edge[i]:
        assert list(flagged) == [ANGLE_NAMES[i]]
        assert flagged[ANGLE_NAMES[i]] == pytest.approx(past[i] - edge[i], abs=0.006)
    assert np.abs(fast.batch(past[None])[0] - fast(past)).max() < 1e-12


def test_fast_and_torch_clamp_alike_over_the_plausible_range(ranged):
    a = np.random.default_rng(5).uniform(PLAUSIBLE_LOW_DEG, PLAUSIBLE_HIGH_DEG, size=(5000, 12))
    fast, exact = FastPipeline(ranged), TorchPipeline(ranged, double=True)
    d = np.abs(np.angle(np.exp(1j * (fast.batch(a) - exact.batch(a)))))
    assert d.max() < 1e-9
    raw, raw_exact = FastPipeline(ranged, clamp=False), TorchPipeline(ranged, double=True, clamp=False)
    assert np.abs(np.angle(np.exp(1j * (raw.batch(a) - raw_exact.batch(a))))).max() < 1e-9
    assert np.abs(raw.batch(a) - fast.batch(a)).max() > 1e-3  # the clamp changes what it should
    clamped = RANGES.clamp(a)
    assert np.abs(np.angle(np.exp(1j * (raw.batch(clamped) - fast.batch(a))))).max() < 1e-12


def test_from_angles_is_the_smallest_and_largest_value():
    a = np.random.default_rng(1).normal(size=(500, 12)) * 20
    r = ir.from_angles(a)
    assert np.array_equal(r.low, a.min(0)) and np.array_equal(r.high, a.max(0))
    with pytest.raises(ir.InputRangeError):
        ir.from_angles(np.zeros((0, 12)))
    with pytest.raises(ir.InputRangeError):
        ir.from_angles(np.zeros((3, 12)))  # low == high
