"""The paired operator dataset: recording, lag compensation, 40 Hz pairing, splits, latent, files."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from app.core.errors import DatasetError
from app.learning.dataset_io import load_dataset, save_dataset
from app.learning.features import robot_features
from app.learning.operator_dataset import (
    FORMAT,
    VERSION,
    build_operator_dataset,
    cli_main,
    estimate_lag,
    fill_latent,
    load_operator_dataset,
    pair_action,
    record_action,
    save_operator_dataset,
    split_actions,
)
from app.learning.vae import GRUVAE, VAEConfig
from app.operator.actions import ACTIONS, get_action
from app.operator.angles import out_of_range
from app.operator.model import human_to_robot
from app.operator.profiles import get_profile

SMALL = tuple(get_action(n) for n in ("shoulder-abduction-60@forward", "elbow-flexion-45@forward",
                                      "pronation-47@bent", "wrist-flexion-48@forward", "multi-joint-03",
                                      "internal-rotation-48@forward"))


@pytest.fixture(scope="module")
def small() -> object:
    return build_operator_dataset(profile=1, seed=0, progress=False, actions=SMALL)


def test_pairs_are_40_hz_windows_of_the_recorded_robot(small):
    assert small.angles.shape == (len(small), 12) and small.windows.shape == (len(small), 2, 14)
    for aid in np.unique(small.action_id):
        t = small.t[small.action_id == aid]
        np.testing.assert_allclose(np.diff(t), 0.025, atol=1e-5)
    np.testing.assert_allclose(small.windows[:, 0], robot_features(small.q), atol=1e-6)
    # The window's second step is the robot 0.1 s (4 pairs) later.
    same = small.action_id[4:] == small.action_id[:-4]
    np.testing.assert_allclose(small.windows[4:, 0][same], small.windows[:-4, 1][same], atol=1e-4)
    assert not any(out_of_range(a) for a in small.angles)
    assert not small.has_latent and np.all(np.isnan(small.latent))


def test_the_simulated_arm_tracks_the_plan_within_its_limits():
    t, q = record_action(get_action("elbow-flexion-60@forward"))
    np.testing.assert_allclose(np.diff(t), 1 / 250.0, atol=1e-9)
    assert np.abs(np.diff(q, axis=0)).max() * 250.0 <= 0.8727 + 1e-6
    np.testing.assert_allclose(q[-1], np.deg2rad(get_action("elbow-flexion-60@forward").via_deg[-1]), atol=1e-3)


def test_lag_is_estimated_from_the_recordings_and_compensated(small):
    lag = small.metadata["lag"]
    assert abs(lag["error_s"]) < 0.04  # within 40 ms of the person's true mean delay (0.45 s)
    assert lag["estimated_s"] == pytest.approx(0.45, abs=0.05)

    # Pairing with the estimate matches the person's pose to the robot better than ignoring the lag.
    profile = get_profile(1)
    action = get_action("shoulder-abduction-60@forward")
    t_r, q_r = record_action(action)
    t_h, a_h = profile.mimic(t_r, q_r, np.random.default_rng(3))
    errors = {}
    for name, value in (("none", 0.0), ("estimated", estimate_lag([(t_r, q_r)], [(t_h, a_h)]))):
        _, angles, q, _ = pair_action(t_r, q_r, t_h, a_h, value)
        errors[name] = np.abs(np.rad2deg(human_to_robot(angles, profile.correspondence) - q))[:, 0].mean()
    assert errors["estimated"] < 0.5 * errors["none"]


@pytest.mark.parametrize("late_s", [0.3, 0.6, 0.9])
def test_a_person_recording_that_starts_late_keeps_the_lag_and_invents_no_pairs(late_s):
    """An operator who connects after the robot started (the first calibration take once reached the search
    bound, 1.0 s, this way): the missing start is motion not seen, not motion extrapolated from a spline."""
    profile = get_profile(1)
    action = get_action("shoulder-abduction-60@forward")
    t_r, q_r = record_action(action)
    t_h, a_h = profile.mimic(t_r, q_r, np.random.default_rng(3))
    full = estimate_lag([(t_r, q_r)], [(t_h, a_h)], max_lag_s=1.0)
    keep = t_h >= t_h[0] + late_s
    late = estimate_lag([(t_r, q_r)], [(t_h[keep], a_h[keep])], max_lag_s=1.0)
    assert late == pytest.approx(full, abs=0.03)

    t, angles, _, _ = pair_action(t_r, q_r, t_h[keep], a_h[keep], late)
    assert t.size > 0 and t[0] + late >= t_h[keep][0]  # no pair reads the person before the first frame
    reference = pair_action(t_r, q_r, t_h, a_h, late)
    inside = np.isin(reference[0], t)
    np.testing.assert_allclose(angles, reference[1][inside], atol=0.5)  # the same person where both have frames


def test_whole_actions_are_held_out_80_10_10_single_and_multi_separately():
    codes = split_actions(0)
    assert np.bincount(codes, minlength=3).tolist() == [70, 8, 8]
    multi = np.array([a.kind == "multi" for a in ACTIONS])
    assert np.bincount(codes[multi], minlength=3).tolist() == [10, 1, 1]
    assert not np.array_equal(codes, split_actions(1))
    np.testing.assert_array_equal(codes, split_actions(0))


def test_split_follows_the_action(small):
    codes = split_actions(0)
    np.testing.assert_array_equal(small.split, codes[small.action_id])


def test_latent_is_the_encoder_mean_of_each_window(small):
    torch.manual_seed(0)
    vae = GRUVAE(VAEConfig())
    filled = fill_latent(small, vae)
    assert filled.has_latent and filled.latent.shape == (len(small), 10)
    with torch.no_grad():
        mu, _ = vae.encode(torch.from_numpy(small.windows[:5]))
    np.testing.assert_allclose(filled.latent[:5], mu.numpy(), atol=1e-5)
    assert len(filled.metadata["vae"]["weights_sha256"]) == 64
    assert np.all(np.isnan(small.latent))  # the original is left alone
    with pytest.raises(TypeError, match="GRUVAE or a ModelBundle"):
        fill_latent(small, object())


def test_file_round_trip_and_clear_errors(small, tmp_path):
    path = tmp_path / "op.safetensors"
    digest = save_operator_dataset(small, path)
    back = load_operator_dataset(path)
    assert back.content_hash == digest and len(back) == len(small)
    np.testing.assert_array_equal(back.angles, small.angles)
    assert back.angles.dtype == np.float32 and back.action_id.dtype == np.int16 and back.split.dtype == np.uint8
    assert back.metadata["profile"] == 1 and back.metadata["counts"]["pairs"] == len(small)

    arrays, meta, _ = load_dataset(path, fmt=FORMAT, version=VERSION)
    del arrays["latent"]
    save_dataset(tmp_path / "broken.safetensors", arrays, meta, fmt=FORMAT, version=VERSION)
    with pytest.raises(DatasetError, match="lacks the arrays latent"):
        load_operator_dataset(tmp_path / "broken.safetensors")
    arrays["latent"] = np.zeros((3, 10), np.float32)
    save_dataset(tmp_path / "short.safetensors", arrays, meta, fmt=FORMAT, version=VERSION)
    with pytest.raises(DatasetError, match="latent has shape"):
        load_operator_dataset(tmp_path / "short.safetensors")
    arrays["latent"] = np.zeros((len(small), 10), np.float32)
    save_dataset(tmp_path / "old.safetensors", arrays, {**meta, "generator_version": 1}, fmt=FORMAT, version=VERSION)
    with pytest.raises(DatasetError, match="generator 1.*regenerate it"):
        load_operator_dataset(tmp_path / "old.safetensors")
    with pytest.raises(DatasetError, match="does not exist"):
        load_operator_dataset(tmp_path / "missing.safetensors")


def test_the_command_builds_about_15000_pairs_from_the_papers_86_actions(tmp_path, capsys):
    out = tmp_path / "operator_profile2.safetensors"
    args = argparse.Namespace(profile=2, seed=0, bundle="none", vae=None, out=str(out), actions="paper")
    assert cli_main(args) == 0
    ds = load_operator_dataset(out)
    assert 14500 <= len(ds) <= 15500  # the paper: 15,043
    assert ds.metadata["counts"]["actions"] == 86
    assert abs(ds.metadata["lag"]["error_s"]) < 0.04
    assert set(np.unique(ds.action_id)) == set(range(86))
    printed = capsys.readouterr().out
    assert "pairs from 86 actions" in printed and "not encoded" in printed
