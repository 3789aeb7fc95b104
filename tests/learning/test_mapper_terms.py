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


def test_the_rotation_term_is_the_distance_of_the_tool_rotations():
    """Independent oracle: Pinocchio's tool rotations; ||R - R*||_F / sqrt(2), about the angle between them."""
    torch.manual_seed(3)
    vae = GRUVAE(VAEConfig()).eval()
    p = operator_pairs(48, seed=5)
    targets_of, fn = mapper_loss(vae, MapperLoss(latent=0.0, rotation=1.0), "gen3")
    y = torch.from_numpy(targets_of(p["windows"]))
    assert y.shape[1] == 10 + 7 + 3 + 3 + 9
    z = torch.randn(48, 10, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        got = float(fn(z, y))
        q_hat = features_to_angles(vae.decode(z)[:, 0]).double().numpy()
    q = features_to_angles(torch.from_numpy(p["windows"][:, 0])).double().numpy()
    kin = Kinematics(get_robot("gen3"))
    dist = [np.linalg.norm(kin.tool_pose(a).rotation - kin.tool_pose(b).rotation) / np.sqrt(2.0)
            for a, b in zip(q_hat, q, strict=True)]
    assert np.mean(dist) > 0.1
    assert got == pytest.approx(float(np.mean(dist)), rel=1e-4)
    # without a rotation term the targets keep their layout (a bundle's recorded methods train as before)
    assert mapper_loss(vae, MapperLoss(latent=0.0, approach=1.0), "gen3")[0](p["windows"]).shape[1] == 23


class _Nominal(torch.nn.Module):
    """A 'mapper' whose decoded command is the nominal correspondence's inverse for bent wrists, differentiable:
    J6 = -r, J7 = -alpha, J5 = P / g5 + alpha from the wrist angles (features in, 14 robot features out)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        from app.operator.model import NOMINAL_GAINS

        a = torch.atan2(x[:, 12:], x[:, :12])  # rad
        deg = torch.rad2deg(a)
        u, v = deg[:, 9] / NOMINAL_GAINS[6], deg[:, 11] / NOMINAL_GAINS[5]
        alpha = torch.atan2(v, u)
        q = torch.zeros(len(x), 7)
        q[:, 5] = -torch.deg2rad(torch.hypot(u, v))
        q[:, 6] = -alpha
        q[:, 4] = torch.deg2rad((deg[:, 7] + deg[:, 10]) / NOMINAL_GAINS[4]) + alpha
        return torch.cat([torch.cos(q), torch.sin(q)], dim=1)


def test_the_wrist_prior_holds_the_wrist_to_the_nominal_correspondence(monkeypatch):
    from app.learning.training import losses
    from app.operator.model import robot_to_human

    class _Identity:
        def __init__(self, vae):
            pass

        def __call__(self, z):
            return z

    monkeypatch.setattr(losses, "FrozenDecoder", _Identity)  # the 'mapper' outputs robot features itself
    rng = np.random.default_rng(0)
    q = np.deg2rad(np.column_stack([np.zeros((64, 4)), rng.uniform(-60, 60, 64), rng.uniform(-80, -25, 64),
                                    rng.uniform(-85, -5, 64)]))
    angles = robot_to_human(q)
    nominal = losses.wrist_prior(None, 1.0, angles, seed=0)
    idx = torch.arange(64)
    assert float(nominal(_Nominal(), idx)) < 1e-4  # the correspondence itself pays nothing

    class _Stiff(_Nominal):  # J5 and J7 turn twice as far as the correspondence turns them
        def forward(self, x):
            f = super().forward(x)
            q = torch.atan2(f[:, 7:], f[:, :7])
            q = q * torch.tensor([1, 1, 1, 1, 2, 1, 2.0])
            return torch.cat([torch.cos(q), torch.sin(q)], dim=1)

    assert float(nominal(_Stiff(), idx)) > 0.005
