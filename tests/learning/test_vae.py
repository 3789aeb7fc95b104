"""The GRU-VAE: shapes, standardisation inside the module, the loss pieces, annealing, and that it learns."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from app.learning.annealing import Constant, CyclicalSigmoid
from app.learning.training.vae import VAETraining, train_vae, vae_joint_mae_deg
from app.learning.vae import GRUVAE, VAEConfig, angular_error, features_to_angles, kl_per_dim
from tests.learning.synthetic import robot_windows

torch.set_num_threads(1)


def test_shapes_follow_the_paper_architecture():
    vae = GRUVAE(VAEConfig())
    x = torch.from_numpy(robot_windows(32)[0])
    mu, logvar = vae.encode(x)
    assert mu.shape == logvar.shape == (32, 10)
    assert vae.decode(mu).shape == (32, 2, 14)
    x_hat, mu2, _ = vae.eval()(x)
    assert x_hat.shape == (32, 2, 14)
    assert torch.equal(mu, mu2)
    assert vae.encoder.num_layers == vae.decoder.num_layers == 2
    assert vae.encoder.hidden_size == vae.decoder.hidden_size == 28
    assert vae.decoder.input_size == 10


def test_standardisation_lives_in_the_module_and_its_state_dict():
    x = torch.from_numpy(robot_windows(500)[0])
    vae = GRUVAE(VAEConfig())
    vae.set_feature_stats(x)
    flat = x.reshape(-1, 14)
    assert torch.allclose(vae.feature_mean, flat.mean(0), atol=1e-5)
    assert torch.allclose(vae.feature_std, flat.std(0), atol=1e-4)
    state = vae.state_dict()
    assert "feature_mean" in state and "feature_std" in state
    # Standardisation inside the module: windows moved by an affine map (a x + b), with stats from the moved
    # windows, encode to the same latent, and decode to the moved features.
    a, b = torch.linspace(0.5, 3.0, 14), torch.linspace(-2.0, 2.0, 14)
    moved = GRUVAE(VAEConfig()).eval()
    moved.load_state_dict(state)
    moved.set_feature_stats(a * x + b)
    vae.eval()
    z = torch.randn(4, 10)
    with torch.no_grad():
        torch.testing.assert_close(moved.encode(a * x[:8] + b)[0], vae.encode(x[:8])[0], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(moved.decode(z), a * vae.decode(z) + b, atol=1e-4, rtol=1e-4)
        # a decoder whose output layer gives 0 (the standardised mean) decodes every z to the feature mean
        vae.to_features.weight.zero_()
        vae.to_features.bias.zero_()
        torch.testing.assert_close(vae.decode(z), flat.mean(0).expand(4, 2, 14), atol=1e-5, rtol=0)


def test_eval_mode_is_deterministic_and_training_mode_samples():
    vae = GRUVAE(VAEConfig())
    x = torch.from_numpy(robot_windows(8)[0])
    vae.eval()
    assert torch.equal(vae(x)[0], vae(x)[0])
    vae.train()
    assert not torch.equal(vae(x)[0], vae(x)[0])


def test_kl_is_zero_for_the_prior_and_positive_otherwise():
    zeros = torch.zeros(3, 10)
    assert torch.allclose(kl_per_dim(zeros, zeros), zeros)
    kl = kl_per_dim(torch.full((3, 10), 0.5), torch.full((3, 10), -1.0))
    expected = -0.5 * (1 - 1.0 - 0.25 - math.exp(-1.0))
    assert torch.allclose(kl, torch.full((3, 10), expected))


def test_angular_error_is_the_wrapped_joint_angle_difference():
    q = torch.tensor([[[179.0, -10.0, 0.0, 0.0, 0.0, 0.0, 0.0]]]).deg2rad()
    q_hat = torch.tensor([[[-179.0, 5.0, 0.0, 0.0, 0.0, 0.0, 90.0]]]).deg2rad()
    feats = torch.cat([q.cos(), q.sin()], -1)
    # a decoded vector of any length gives the same angle
    feats_hat = 3.0 * torch.cat([q_hat.cos(), q_hat.sin()], -1)
    err = angular_error(feats_hat, feats).rad2deg()[0, 0]
    assert torch.allclose(err, torch.tensor([2.0, 15.0, 0, 0, 0, 0, 90.0]), atol=1e-4)
    assert torch.allclose(features_to_angles(feats), q, atol=1e-6)


def test_cyclical_sigmoid_annealing_has_four_restarts_up_to_the_maximum():
    beta = CyclicalSigmoid(total_steps=4000, cycles=4, max_beta=0.1)
    values = np.array([beta(s) for s in range(4000)])
    assert values.max() == pytest.approx(0.1)
    assert values[0] < 0.001
    starts = [s for s in range(1, 4000) if values[s] < values[s - 1] - 0.05]
    assert starts == [1000, 2000, 3000]
    assert np.all(np.diff(values[:500]) >= 0)  # rising through the ramp
    assert np.all(values[500:1000] == pytest.approx(0.1))  # then held
    assert Constant(0.1)(0) == 0.1


def test_training_reduces_reconstruction_error_and_is_reproducible():
    windows, split, _ = robot_windows(3000, seed=3)
    t = VAETraining(steps=300, batch=256, eval_every=100, warmup=20)
    untrained = GRUVAE(VAEConfig())
    untrained.set_feature_stats(torch.from_numpy(windows[split == 0]))
    before = vae_joint_mae_deg(untrained, windows[split == 2]).mean()
    vae, info = train_vae((windows, split), training=t, seed=5, progress=False)
    assert info["test_mae_deg"] < 0.6 * before
    assert len(info["test_joint_mae_deg"]) == 7
    assert [row["step"] for row in info["history"]] == [100, 200, 300]
    again, _ = train_vae((windows, split), training=replace_steps(t, 20), seed=5, progress=False)
    twice, _ = train_vae((windows, split), training=replace_steps(t, 20), seed=5, progress=False)
    for a, b in zip(again.state_dict().values(), twice.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def replace_steps(t: VAETraining, steps: int) -> VAETraining:
    from dataclasses import replace

    return replace(t, steps=steps, eval_every=10)


def test_a_dataset_without_training_windows_is_refused():
    windows, _, _ = robot_windows(10)
    with pytest.raises(ValueError, match="no training windows"):
        train_vae((windows, np.full(10, 2, np.uint8)), steps=1, progress=False)
    with pytest.raises(ValueError, match=r"\(N, T, 14\)"):
        train_vae((windows[:, :, :7], np.zeros(10, np.uint8)), steps=1, progress=False)
