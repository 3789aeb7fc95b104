"""The latent mapper and the direct baseline: the paper's layout, scaling inside the module, and learning."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from app.learning.features import human_features
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.training.mapper import (
    MapperTraining,
    as_pairs,
    pipeline_joint_mae_deg,
    train_baseline,
    train_mapper,
)
from app.learning.training.vae import VAETraining, train_vae
from app.learning.vae import encode_means
from tests.learning.synthetic import operator_pairs

torch.set_num_threads(1)


def test_layout_is_24_32_40_20_10_with_selu_and_dropout_after_the_second_layer():
    m = LatentMapper(MapperConfig())
    kinds = [type(layer).__name__ for layer in m.net]
    assert kinds == ["Linear", "SELU", "Linear", "SELU", "Dropout", "Linear", "SELU", "Linear"]
    sizes = [(layer.in_features, layer.out_features) for layer in m.linears()]
    assert sizes == [(24, 32), (32, 40), (40, 20), (20, 10)]
    assert next(x for x in m.net if isinstance(x, nn.Dropout)).p == 0.5
    assert DirectBaseline().linears()[-1].out_features == 14


def test_dropout_is_active_only_in_training_mode():
    m = LatentMapper(MapperConfig())
    x = torch.randn(64, 24)
    m.eval()
    assert torch.equal(m(x), m(x))
    m.train()
    assert not torch.equal(m(x), m(x))


def test_scaling_buffers_standardise_inputs_and_restore_outputs():
    torch.manual_seed(0)
    m = LatentMapper(MapperConfig()).eval()
    x, y = torch.randn(500, 24) * 3 + 1, torch.randn(500, 10) * 0.5 - 2
    m.set_stats(x, y)
    assert torch.allclose(m.in_mean, x.mean(0), atol=1e-5)
    assert torch.allclose(m.out_std, y.std(0), atol=1e-5)
    # Standardisation inside the module means data moved by any affine map, with stats taken from the moved data,
    # gives the same network input, and outputs moved by the output map: m2(a x + b) == c m(x) + d.
    a, b = torch.linspace(0.5, 4.0, 24), torch.linspace(-3.0, 3.0, 24)
    c, d = torch.linspace(0.2, 2.0, 10), torch.linspace(5.0, -5.0, 10)
    moved = LatentMapper(MapperConfig()).eval()
    moved.load_state_dict(m.state_dict())
    moved.set_stats(a * x + b, c * y + d)
    with torch.no_grad():
        torch.testing.assert_close(moved(a * x[:50] + b), c * m(x[:50]) + d, atol=1e-4, rtol=1e-4)
        # a network whose last layer outputs 0 maps every input to the output mean
        last = m.linears()[-1]
        last.weight.zero_()
        last.bias.zero_()
        torch.testing.assert_close(m(x[:5]), y.mean(0).expand(5, 10), atol=1e-5, rtol=0)


def test_mapper_learns_the_encoder_means_and_drives_the_decoder():
    torch.manual_seed(0)
    p = operator_pairs(4000, seed=2)
    vae, _ = train_vae((p["windows"], p["split"]), training=VAETraining(steps=400, batch=256, eval_every=400),
                       progress=False)
    pairs = as_pairs(p)
    z = encode_means(vae, pairs.windows)
    val = pairs.split == 1
    untrained = LatentMapper(MapperConfig())
    untrained.set_stats(torch.from_numpy(human_features(pairs.angles).astype(np.float32)), torch.from_numpy(z))
    before = pipeline_joint_mae_deg(vae, untrained, pairs.angles[val], pairs.windows[val]).mean()
    mapper, info = train_mapper(pairs, vae, steps=1500, training=MapperTraining(eval_every=500), progress=False)
    assert info["val_pairs"] == int(val.sum()) and info["train_pairs"] == int((pairs.split == 0).sum())
    assert info["val_latent_mae"] < 0.5 * float(np.abs(z[val] - z[pairs.split == 0].mean(0)).mean())
    assert np.mean(info["val_joint_mae_deg"]) < 0.5 * before
    assert not mapper.training


def test_baseline_learns_the_command_step_directly():
    torch.manual_seed(0)
    p = operator_pairs(4000, seed=3)
    base, info = train_baseline(p, steps=1500, training=MapperTraining(eval_every=500), progress=False)
    # no benchmark holds a figure for these synthetic pairs: measured 2.25 deg (2.22 with pairs seed 4), so
    # 3.5 deg is ~1.5x that
    assert np.mean(info["val_joint_mae_deg"]) < 3.5
    assert info["history"][-1]["val_loss"] < info["history"][0]["val_loss"]


def test_bad_pairs_are_refused_with_the_shape():
    with pytest.raises(ValueError, match=r"\(N, 12\) degrees"):
        as_pairs((np.zeros((5, 11)), np.zeros((5, 2, 14))))
    with pytest.raises(ValueError, match=r"\(N, 2, 14\) matching 5"):
        as_pairs((np.zeros((5, 12)), np.zeros((4, 2, 14))))
