"""A dataset's fingerprint (app.learning.dataset_io.fingerprint) tells the same dataset rebuilt on a machine whose
arithmetic differs in the last bits (its hash then differs) from a changed one."""

from __future__ import annotations

import numpy as np
import pytest

from app.learning.dataset_io import content_hash, fingerprint, fingerprint_differences, same_dataset


@pytest.fixture
def arrays():
    rng = np.random.default_rng(3)
    return {"windows": rng.uniform(-1, 1, (2000, 2, 14)).astype(np.float32),
            "angles": rng.uniform(-90, 90, (2000, 12)).astype(np.float32),
            "split": rng.integers(0, 3, 2000).astype(np.uint8), "t": np.arange(2000, dtype=np.float64) / 40}


def _last_bits(a: np.ndarray, seed: int) -> np.ndarray:
    """`a` with every value moved by one unit in the last place, either way (another CPU's rounding)."""
    step = np.where(np.random.default_rng(seed).random(a.shape) < 0.5, -np.inf, np.inf).astype(a.dtype)
    return np.nextafter(a, step)


def test_the_same_dataset_with_other_rounding_matches_though_its_hash_differs(arrays):
    recorded, digest = fingerprint(arrays), content_hash(arrays)
    other = {k: (_last_bits(v, 1) if v.dtype.kind == "f" else v.copy()) for k, v in arrays.items()}
    assert content_hash(other) != digest
    assert fingerprint_differences(other, recorded) == []
    assert same_dataset(other, digest, recorded)
    assert not same_dataset(other, digest, None)  # without a fingerprint only the exact bytes count


@pytest.mark.parametrize("change, name", [
    (lambda a: a.__setitem__("windows", a["windows"] + np.float32(1e-3) * (np.arange(2000) % 10 == 0)[:, None, None]),
     "windows"),  # a tenth of the windows moved by 1e-3
    (lambda a: a["split"].__setitem__(7, (a["split"][7] + 1) % 3), "split"),  # one frame in another split
    (lambda a: a.__setitem__("angles", a["angles"][:-1]), "angles"),  # a frame fewer
    (lambda a: a.__setitem__("t", a["t"].astype(np.float32)), "t"),  # another dtype
    (lambda a: a.pop("t"), "t"),  # an array gone
])
def test_a_changed_dataset_does_not_match_and_the_array_is_named(arrays, change, name):
    recorded, digest = fingerprint(arrays), content_hash(arrays)
    changed = {k: v.copy() for k, v in arrays.items()}
    change(changed)
    assert fingerprint_differences(changed, recorded) == [name]
    assert not same_dataset(changed, digest, recorded)


def test_a_fingerprint_is_json(arrays):
    import json

    assert json.loads(json.dumps(fingerprint(arrays))) == fingerprint(arrays)
