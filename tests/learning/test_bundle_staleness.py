"""The shipped bundle was trained on the datasets the current code builds: its recorded dataset hashes (bundle
metadata `dataset_hashes`, written by `embody train default`) equal the hashes of the robot dataset and the
profile-1 operator pairs rebuilt here, so a change to dataset generation cannot leave the bundle silently stale.
A failure means: retrain it with `embody train default` (and record its figures in test_shipped_bundle.py).

Both hashes are app.learning.dataset_io.content_hash over the arrays: the robot dataset with its defaults (500
trajectories, seed 0), the operator pairs of profile 1 with the bundle's training seed and demonstration set
(`training.method.actions`, an `app.operator.actions.ACTION_SETS` name), encoded by the bundle's VAE, as
`embody train default` builds them. On a machine whose arithmetic differs from the training machine's in the
last bits (another CPU's vector kernels), the bytes and so the hash differ; the bundle's `dataset_fingerprints`
then decide (`dataset_io.same_dataset`: equal integer arrays, float statistics equal to rounding).
"""

from __future__ import annotations

import pytest

from app.core.paths import models_dir
from app.learning.bundle import load_bundle
from app.learning.dataset_io import fingerprint_differences, same_dataset
from app.learning.operator_dataset import build_operator_dataset
from app.learning.robot_dataset import generate_robot_dataset
from app.operator.actions import ACTION_SETS, DEFAULT_ACTION_SET


@pytest.fixture(scope="module")
def shipped():
    bundle = load_bundle(models_dir() / "default.safetensors")
    return bundle, bundle.metadata.get("dataset_hashes") or {}


def test_the_shipped_bundle_records_both_dataset_hashes_and_fingerprints(shipped):
    bundle, hashes = shipped
    assert len(hashes.get("robot", "")) == 64 and len(hashes.get("operator_profile1", "")) == 64
    assert set(bundle.metadata.get("dataset_fingerprints") or {}) >= {"robot", "operator_profile1"}


def _same(bundle, hashes, name, arrays):
    recorded = (bundle.metadata.get("dataset_fingerprints") or {}).get(name)
    return same_dataset(arrays, hashes[name], recorded), fingerprint_differences(arrays, recorded or {})


def test_the_shipped_vae_was_trained_on_the_robot_dataset_this_code_builds(shipped):
    bundle, hashes = shipped
    arrays, _ = generate_robot_dataset(progress=False)
    same, differ = _same(bundle, hashes, "robot", arrays)
    assert same, f"retrain the shipped bundle: embody train default (arrays that differ: {differ})"


def test_the_shipped_mapper_was_trained_on_the_operator_pairs_this_code_builds(shipped):
    bundle, hashes = shipped
    training = bundle.metadata.get("training") or {}
    actions = (training.get("method") or {}).get("actions") or DEFAULT_ACTION_SET
    ds = build_operator_dataset(profile=1, vae=bundle, seed=int(training.get("seed", 0)),
                                actions=ACTION_SETS[actions])
    same, differ = _same(bundle, hashes, "operator_profile1", ds.arrays())
    assert same, f"retrain the shipped bundle: embody train default (arrays that differ: {differ})"
