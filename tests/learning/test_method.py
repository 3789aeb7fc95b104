"""The mapper's method: the paper's configuration kept by name, the loss terms through the decoder, the extra
multi-joint demonstrations."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from app.learning.bundle import load_bundle_bytes, new_bundle, save_bundle, to_bytes
from app.learning.dataset_io import content_hash, fingerprint
from app.learning.operator_dataset import build_operator_dataset
from app.learning.training.cli import _given_vae
from app.learning.training.losses import PAPER_LOSS, MapperLoss, mapper_loss
from app.learning.training.mapper import METHODS, MapperTraining, train_mapper
from app.learning.training.vae import VAETraining, train_vae
from app.learning.vae import features_to_angles
from app.operator.actions import (
    ACTION_SETS,
    ACTIONS,
    EXTRA_ACTIONS,
    EXTRA_COUNT,
    EXTRA_FIRST_ID,
    MIN_REST_BEND_DEG,
    is_extra,
    random_actions,
)
from tests.learning.synthetic import operator_pairs

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def vae():
    torch.manual_seed(0)
    p = operator_pairs(1500, seed=3)
    model, _ = train_vae((p["windows"], p["split"]), training=VAETraining(steps=150, batch=256, eval_every=150),
                         progress=False)
    return model


def test_the_paper_configuration_is_the_papers():
    m = METHODS["paper"]
    assert m.dropout == 0.5 and m.loss == PAPER_LOSS == MapperLoss(latent=1.0)
    assert not m.loss.through_decoder
    assert m.training == MapperTraining(epochs=500, batch=256, lr=1e-3, lr_min=1e-3)
    assert ACTION_SETS[m.actions] == ACTIONS and len(ACTIONS) == 86
    d = METHODS["default"]
    assert d.loss.through_decoder and ACTION_SETS[d.actions] == ACTIONS + EXTRA_ACTIONS


def test_the_tool_term_is_the_forward_kinematics_distance_of_the_decoded_command(vae, kin):
    """Independent oracle: Pinocchio's tool positions of the decoded and the true step 0."""
    p = operator_pairs(64, seed=8)
    targets_of, fn = mapper_loss(vae, MapperLoss(latent=0.0, tool=1.0), "gen3")
    y = torch.from_numpy(targets_of(p["windows"]))
    z = y[:, :10] + 0.3 * torch.randn(64, 10, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        got = float(fn(z, y))
        q_hat = features_to_angles(vae.decode(z)[:, 0]).double().numpy()
    q = features_to_angles(torch.from_numpy(p["windows"][:, 0])).double().numpy()
    dist = [np.linalg.norm(kin.tool_position(a) - kin.tool_position(b)) for a, b in zip(q_hat, q, strict=True)]
    assert got == pytest.approx(10.0 * np.mean(dist), rel=1e-4)  # units of 10 cm
    joint_fn = mapper_loss(vae, MapperLoss(latent=0.0, joint=1.0), "gen3")[1]
    err = np.abs(np.angle(np.exp(1j * (q_hat - q))))
    with torch.no_grad():
        assert float(joint_fn(z, y)) == pytest.approx(err.mean(), rel=1e-4)


def test_training_through_the_decoder_leaves_the_vae_untouched_and_lowers_the_tool_term(vae):
    p = operator_pairs(1500, seed=3)
    before = {k: v.clone() for k, v in vae.state_dict().items()}
    loss = MapperLoss(joint=1.0, tool=1.0)
    t = MapperTraining(eval_every=1000)
    mapper, info = train_mapper(p, vae, seed=0, steps=300, training=t, loss=loss, progress=False)
    assert all(torch.equal(before[k], v) for k, v in vae.state_dict().items())
    assert info["loss"]["tool"] == 1.0
    plain, _ = train_mapper(p, vae, seed=0, steps=300, training=t, progress=False)
    targets_of, tool_fn = mapper_loss(vae, MapperLoss(latent=0.0, tool=1.0), "gen3")
    val = p["split"] == 1
    x = torch.from_numpy(np.concatenate([np.cos(np.deg2rad(p["angles"][val])),
                                         np.sin(np.deg2rad(p["angles"][val]))], 1).astype(np.float32))
    y = torch.from_numpy(targets_of(p["windows"][val]))
    with torch.no_grad():
        assert float(tool_fn(mapper(x), y)) < float(tool_fn(plain(x), y))


def test_the_extra_demonstrations_are_mimicable_multi_joint_poses_that_all_train():
    assert len(EXTRA_ACTIONS) == EXTRA_COUNT
    assert [a.id for a in EXTRA_ACTIONS] == list(range(EXTRA_FIRST_ID, EXTRA_FIRST_ID + EXTRA_COUNT))
    assert len(ACTIONS) <= EXTRA_FIRST_ID and EXTRA_FIRST_ID + EXTRA_COUNT <= 1000  # novel ids start at 1000
    names = {a.name for a in ACTIONS}
    novel = {tuple(a.via_deg[1]) for a in random_actions(20, 1000)}
    for a in EXTRA_ACTIONS:
        start, end = np.array(a.via_deg[0]), np.array(a.via_deg[1])
        assert a.kind == "multi" and a.name not in names
        assert np.sum(np.abs(end - start) >= 15.0) >= 3
        assert min(abs(start[5]), abs(end[5])) >= MIN_REST_BEND_DEG
        assert tuple(a.via_deg[1]) not in novel  # evaluation's novel configurations stay unseen
    assert list(is_extra(np.array([0, 85, EXTRA_FIRST_ID, EXTRA_FIRST_ID + EXTRA_COUNT, 1000]))) == [
        False, False, True, False, False]
    held = [a for a in ACTIONS if a.kind == "multi"][:2] + list(EXTRA_ACTIONS[:2])
    ds = build_operator_dataset(profile=1, seed=0, progress=False, actions=tuple(held))
    ref = build_operator_dataset(profile=1, seed=0, progress=False, actions=tuple(held[:2]))
    extra = is_extra(ds.action_id)
    assert extra.any() and np.all(ds.split[extra] == 0)
    assert np.array_equal(ds.split[~extra], ref.split)  # the 86's split is unchanged


class _RobotData:
    """What `_given_vae` reads of a robot dataset: its arrays and their content hash."""

    def __init__(self, windows: np.ndarray) -> None:
        self._arrays = {"windows": windows}
        self.content_hash = content_hash(self._arrays)

    def arrays(self) -> dict[str, np.ndarray]:
        return self._arrays


def test_a_given_vae_must_come_from_the_current_robot_dataset(vae, tmp_path):
    windows = np.random.default_rng(0).uniform(-1, 1, (500, 2, 14)).astype(np.float32)
    current = _RobotData(windows)
    path = tmp_path / "vae.safetensors"
    save_bundle(new_bundle(vae, dataset_hashes={"robot": current.content_hash}, training={"vae": {"seed": 0}},
                           metrics={"vae_test_mae_deg": 1.5}), path)
    model, info = _given_vae(str(path), current)
    assert info["test_mae_deg"] == 1.5 and str(path) in info["from"]
    assert torch.equal(next(iter(model.state_dict().values())), next(iter(vae.state_dict().values())))
    with pytest.raises(ValueError, match=f"trained on robot dataset {current.content_hash}"):
        _given_vae(str(path), _RobotData(windows + np.float32(0.01)))
    # the same windows with another machine's rounding: accepted on the recorded fingerprint, refused without it
    rounded = _RobotData(np.nextafter(windows, np.float32(np.inf)))
    with pytest.raises(ValueError):
        _given_vae(str(path), rounded)
    save_bundle(new_bundle(vae, dataset_hashes={"robot": current.content_hash}, training={"vae": {"seed": 0}},
                           dataset_fingerprints={"robot": fingerprint(current.arrays())}), path, overwrite=True)
    assert _given_vae(str(path), rounded)[0] is not None
    assert load_bundle_bytes(to_bytes(new_bundle(vae))).mapper is None


def test_the_cli_knows_the_paper_switch():
    from app.cli import build_parser

    args = build_parser().parse_args(["train", "default", "--paper", "--vae", "v.safetensors"])
    assert isinstance(args, argparse.Namespace) and args.paper and args.vae == "v.safetensors"
