"""The mapper loss terms beyond the joint and tool ones: the tool approach axis and the null-space spin prior."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.learning.features import human_features
from app.learning.mapper import MapperConfig
from app.learning.training.losses import SPIN_ANGLES, MapperLoss, mapper_loss, null_space_spin
from app.learning.training.mapper import MapperTraining, train_mapper
from app.learning.training.vae import VAETraining, train_vae
from app.learning.vae import GRUVAE, VAEConfig, features_to_angles
from app.operator.angles import ANGLE_NAMES
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics
from tests.learning.synthetic import operator_pairs

torch.set_num_threads(1)


def test_the_approach_term_is_the_distance_of_the_tool_approach_axes():
    """Independent oracle: Pinocchio's tool rotations of the decoded and the true command step."""
    torch.manual_seed(3)
    vae = GRUVAE(VAEConfig()).eval()
    p = operator_pairs(48, seed=5)
    targets_of, fn = mapper_loss(vae, MapperLoss(latent=0.0, approach=1.0), "gen3")
    y = torch.from_numpy(targets_of(p["windows"]))
    z = torch.randn(48, 10, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        got = float(fn(z, y))
        q_hat = features_to_angles(vae.decode(z)[:, 0]).double().numpy()
    q = features_to_angles(torch.from_numpy(p["windows"][:, 0])).double().numpy()
    kin = Kinematics(get_robot("gen3"))
    dist = [np.linalg.norm(kin.tool_pose(a).rotation[:, 2] - kin.tool_pose(b).rotation[:, 2])
            for a, b in zip(q_hat, q, strict=True)]
    assert np.mean(dist) > 0.1  # a random latent is far off: the term is not trivially small
    assert got == pytest.approx(float(np.mean(dist)), rel=1e-4)


def test_the_spin_measure_is_the_part_of_j5_and_j7_that_cancels():
    d = torch.zeros(4, 7)
    d[0, 4], d[0, 6] = 0.3, -0.1  # counter-rotation: 0.1 cancels
    d[1, 4], d[1, 6] = 0.3, 0.1  # together: nothing cancels
    d[2, 4], d[2, 6] = -0.2, 0.2  # pure spin
    d[3, 5] = 1.0  # J6 alone
    assert null_space_spin(d).tolist() == pytest.approx([0.1, 0.0, 0.2, 0.0])
    assert [ANGLE_NAMES[i] for i in SPIN_ANGLES] == [
        "jRightShoulder_x", "jRightShoulder_y", "jRightShoulder_z", "jRightElbow_x", "jRightElbow_y", "jRightElbow_z"]


def _spin_of(vae, mapper, angles: np.ndarray) -> float:
    """Mean null-space spin (deg) of the decoded command over 5 deg steps of each shoulder / elbow angle."""
    mapper.eval()
    out = []
    with torch.no_grad():
        q0 = features_to_angles(vae.decode(mapper(torch.from_numpy(human_features(angles).astype(np.float32))))[:, 0])
        for i in SPIN_ANGLES:
            moved = angles.copy()
            moved[:, i] += 5.0
            q1 = features_to_angles(vae.decode(mapper(torch.from_numpy(human_features(moved).astype(np.float32))))
                                    [:, 0])
            d = q1 - q0
            out.append(null_space_spin(torch.atan2(torch.sin(d), torch.cos(d))).mean())
    return float(np.rad2deg(np.mean(out)))


def test_the_spin_prior_lowers_the_null_space_spin_of_a_trained_mapper():
    torch.manual_seed(0)
    p = operator_pairs(1500, seed=4)
    vae, _ = train_vae((p["windows"], p["split"]), training=VAETraining(steps=150, batch=256, eval_every=150),
                       progress=False)
    t = MapperTraining(eval_every=1000)
    cfg = MapperConfig(outputs=10, dropout=0.0)
    plain, _ = train_mapper(p, vae, cfg, seed=0, steps=250, training=t, progress=False,
                            loss=MapperLoss(joint=1.0))
    prior, info = train_mapper(p, vae, cfg, seed=0, steps=250, training=t, progress=False,
                               loss=MapperLoss(joint=1.0, spin=30.0))
    assert info["loss"]["spin"] == 30.0
    val = p["angles"][p["split"] == 1]
    with_prior, without = _spin_of(vae, prior, val), _spin_of(vae, plain, val)
    assert with_prior < 0.7 * without, (with_prior, without)
