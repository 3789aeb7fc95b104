"""What the mapper minimises (`MapperLoss`), and the terms stated through the frozen VAE decoder.

`mapper_loss(vae, loss, robot)` gives the targets of a batch of windows and the loss of a predicted latent
against them; `spin_prior` is the null-space smoothness term that needs the network itself.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from app.learning.torch_kinematics import TorchToolPose
from app.learning.vae import GRUVAE, encode_means, features_to_angles
from app.operator.model import human_to_robot
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics


@dataclass(frozen=True)
class MapperLoss:
    """What the mapper minimises. `latent`: MAE against the encoder's latent means (the paper's loss). The other
    terms are measured through the frozen VAE decoder on the command step, where the robot is judged:
    `joint`, the mean |joint angle error| (rad) against the window's step 0; `tool`, the mean tool position
    error (units of 10 cm, so 1 cm weighs 0.1) through the torch forward kinematics; `approach`, the mean
    distance between the tool's true and decoded approach axes (unit vectors: about the angle between them,
    rad), the orientation the position does not show; `null_space`, the mean |error| of J5 - J7 (rad), the
    wrist spin the sum J5 + J7 does not show (inside `joint` it counts once among seven joints); `spin`, a
    smoothness prior on the null space: each training frame's shoulder and elbow angles (the motions whose
    sweeps must not spin the wrist) are moved by a random `SPIN_STEP_DEG`-sized step and the part of the
    decoded J5 and J7 changes that cancels in J5 + J7 is penalised (rad; app.learning.sweeps' spin measure),
    on the first `SPIN_BATCH` frames of each batch; `rotation`, the mean distance between the tool's true and
    decoded orientations, ||R - R*||_F / sqrt(2) (about the rotation angle between them, rad): the full
    orientation, the roll about the approach axis included, which the approach term leaves free; `wrist`, a
    prior on the wrist's correspondence: each frame's wrist flexion and deviation are moved by a random
    `WRIST_STEP_DEG`-sized step and the decoded J5, J6, J7 changes are held to the nominal correspondence's
    changes for that step (mean |difference|, rad; app.operator.model.human_to_robot), on the frames whose
    wrist is bent `WRIST_BENT_DEG` or more (at a straight wrist the correspondence leaves J5 - J7 free)."""

    latent: float = 1.0
    joint: float = 0.0
    tool: float = 0.0
    null_space: float = 0.0
    approach: float = 0.0
    spin: float = 0.0
    rotation: float = 0.0
    wrist: float = 0.0

    @property
    def through_decoder(self) -> bool:
        return bool(self.joint or self.tool or self.null_space or self.approach or self.spin or self.rotation
                    or self.wrist)


#: The paper's mapper loss: latent MAE alone.
PAPER_LOSS = MapperLoss()


def wrapped(d: torch.Tensor) -> torch.Tensor:
    """Angle differences (rad) wrapped into (-pi, pi]: atan2 of their sine and cosine, differentiable."""
    return torch.atan2(torch.sin(d), torch.cos(d))


def mapper_loss(vae: GRUVAE, loss: MapperLoss, robot: str) -> tuple[
        Callable[[np.ndarray], np.ndarray], Callable[[torch.Tensor, torch.Tensor], torch.Tensor]]:
    """(targets_of(windows) -> (N, k) float32 targets, loss(predicted latent, targets)) for `loss`: the targets
    are the latent means, then (terms through the decoder only) the command step's joints, tool position and
    tool approach axis, then (with a rotation term) the tool's whole rotation matrix, row-major."""
    n_lat = vae.config.latent
    if not loss.through_decoder:
        def latent_only(windows: np.ndarray) -> np.ndarray:
            return encode_means(vae, windows)
        return latent_only, lambda z, y: loss.latent * F.l1_loss(z, y)

    fk = TorchToolPose(Kinematics(get_robot(robot)))
    decoder = FrozenDecoder(vae)

    def targets_of(windows: np.ndarray) -> np.ndarray:
        q = features_to_angles(torch.from_numpy(np.asarray(windows[:, 0], np.float32)))
        with torch.no_grad():
            xyz, rot = fk(q)
        cols = [encode_means(vae, windows), q.numpy(), xyz.numpy(), rot[:, :, 2].numpy()]
        if loss.rotation:
            cols.append(rot.flatten(1).numpy())
        return np.concatenate(cols, axis=1).astype(np.float32)

    def fn(z: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        total = loss.latent * F.l1_loss(z, y[:, :n_lat]) if loss.latent else z.new_zeros(())
        q_hat = features_to_angles(decoder(z))
        q = y[:, n_lat:n_lat + 7]
        d = q_hat - q
        err = wrapped(d)
        if loss.joint:
            total = total + loss.joint * err.abs().mean()
        if loss.null_space:
            spin = err[:, 4] - err[:, 6]
            total = total + loss.null_space * wrapped(spin).abs().mean()
        if loss.tool or loss.approach or loss.rotation:
            xyz, rot = fk(q_hat)
            if loss.tool:
                total = total + loss.tool * 10.0 * (xyz - y[:, n_lat + 7:n_lat + 10]).norm(dim=1).mean()
            if loss.approach:
                total = total + loss.approach * (rot[:, :, 2] - y[:, n_lat + 10:n_lat + 13]).norm(dim=1).mean()
            if loss.rotation:
                r_true = y[:, n_lat + 13:n_lat + 22]
                total = total + loss.rotation * (rot.flatten(1) - r_true).norm(dim=1).mean() / math.sqrt(2.0)
        return total

    return targets_of, fn


#: The spin prior's step: each shoulder and elbow angle moves by N(0, SPIN_STEP_DEG^2) degrees.
SPIN_STEP_DEG = 5.0
#: Frames of each batch the spin prior is evaluated on (a second decoder pass over them).
SPIN_BATCH = 256
#: The operator angles the spin prior moves (`ANGLE_NAMES` indices: jRightShoulder x/y/z, jRightElbow x/y/z):
#: abduction, flexion, rotation, elbow flexion and pronation, whose sweeps must not spin the wrist.
SPIN_ANGLES = (3, 4, 5, 6, 7, 8)


def null_space_spin(d: torch.Tensor) -> torch.Tensor:
    """(B, 7) joint changes (rad) -> (B,) the part of the J5 and J7 changes that cancels in J5 + J7:
    (|d5| + |d7| - |d5 + d7|) / 2 (app.learning.sweeps' spin, per step)."""
    d5, d7 = d[:, 4], d[:, 6]
    return 0.5 * (d5.abs() + d7.abs() - (d5 + d7).abs())


def spin_prior(vae: GRUVAE, weight: float, angles_deg: np.ndarray, seed: int
               ) -> Callable[[nn.Module, torch.Tensor], torch.Tensor]:
    """The `MapperLoss.spin` term: `weight` * mean null-space spin of the decoded command between each frame
    and the frame with its shoulder and elbow angles moved by a random step (see `MapperLoss`)."""
    decoder = FrozenDecoder(vae)
    angles = torch.from_numpy(np.deg2rad(np.asarray(angles_deg, np.float32)))
    cols = torch.tensor(SPIN_ANGLES)
    gen = torch.Generator().manual_seed(seed * 7919 + 17)

    def features(a: torch.Tensor) -> torch.Tensor:
        return torch.cat([torch.cos(a), torch.sin(a)], dim=1)

    def term(net: nn.Module, idx: torch.Tensor) -> torch.Tensor:
        a = angles[idx[:SPIN_BATCH]]
        step = torch.zeros_like(a)
        step[:, cols] = torch.randn(len(a), len(cols), generator=gen) * math.radians(SPIN_STEP_DEG)
        dev = next(net.parameters()).device
        q = features_to_angles(decoder(net(features(torch.cat([a, a + step])).to(dev))))
        d = q[len(a):] - q[:len(a)]
        return weight * null_space_spin(wrapped(d)).mean()

    return term


#: The wrist prior's step: wrist flexion and deviation (jRightWrist_z, _x) each move by N(0, WRIST_STEP_DEG^2) deg.
WRIST_STEP_DEG = 5.0
#: The wrist prior holds frames whose nominal wrist bend |J6| is at least this (deg) before and after the step.
WRIST_BENT_DEG = 10.0
#: The operator angles the wrist prior moves (`ANGLE_NAMES` indices: jRightWrist_x, jRightWrist_z).
WRIST_ANGLES = (9, 11)


def wrist_prior(vae: GRUVAE, weight: float, angles_deg: np.ndarray, seed: int
                ) -> Callable[[nn.Module, torch.Tensor], torch.Tensor]:
    """The `MapperLoss.wrist` term: `weight` * mean |decoded (J5, J6, J7) change - the nominal correspondence's
    change| (rad) when each frame's wrist flexion and deviation move by a random step (see `MapperLoss`)."""
    decoder = FrozenDecoder(vae)
    angles = np.asarray(angles_deg, np.float64)
    rng = np.random.default_rng(seed * 7919 + 29)
    cols = list(WRIST_ANGLES)

    def features(a: np.ndarray) -> torch.Tensor:
        r = np.deg2rad(a)
        return torch.from_numpy(np.concatenate([np.cos(r), np.sin(r)], axis=1).astype(np.float32))

    def term(net: nn.Module, idx: torch.Tensor) -> torch.Tensor:
        a = angles[idx[:SPIN_BATCH].cpu().numpy()]
        b = a.copy()
        b[:, cols] += rng.normal(0.0, WRIST_STEP_DEG, size=(len(a), len(cols)))
        q0, q1 = human_to_robot(a), human_to_robot(b)
        bent = np.minimum(np.abs(q0[:, 5]), np.abs(q1[:, 5])) >= math.radians(WRIST_BENT_DEG)
        dev = next(net.parameters(), idx).device
        if not bent.any():
            return torch.zeros((), device=dev)
        target = torch.from_numpy(np.angle(np.exp(1j * (q1 - q0)))[bent][:, 4:7].astype(np.float32)).to(dev)
        q = features_to_angles(decoder(net(torch.cat([features(a[bent]), features(b[bent])]).to(dev))))
        n = int(bent.sum())
        d = wrapped(q[n:] - q[:n])[:, 4:7]
        return weight * (d - target).abs().mean()

    return term


class FrozenDecoder:
    """The VAE's decoded command step (B, latent) -> (B, 14), with its weights out of the optimiser's reach
    (no gradient is kept for them; the mapper's flows through)."""

    def __init__(self, vae: GRUVAE) -> None:
        self.vae = copy.deepcopy(vae).eval()
        for prm in self.vae.parameters():
            prm.requires_grad_(False)

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        """Step 0 alone: the decoder is causal from h0 = 0, so one GRU step gives exactly `decode(z)[:, 0]`."""
        vae = self.vae
        if vae.feature_mean.device != z.device:
            vae.to(z.device)
        out, _ = vae.decoder(z.unsqueeze(1))  # (B, 1, hidden)
        return vae.to_features(out[:, 0]) * vae.feature_std + vae.feature_mean
