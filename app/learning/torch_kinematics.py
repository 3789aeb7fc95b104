"""The robot's forward kinematics in torch: joint angles -> tool pose, differentiable, batched.

A training loss can then be stated where the robot is judged, at the tool (`app.learning.training.losses`' tool term),
with gradients through the decoded joints. The chain is the one `app.robots.fast_kinematics.pack_chain` reads out
of the Pinocchio model (each joint's placement in its parent's frame and its axis, then the tool frame's
placement), so this computes Pinocchio's tool pose (tests hold it to 1e-6 m and rad against `Kinematics`): per
joint, T <- T * placement * Rot(axis, q_i) with Rot by Rodrigues' formula, which is exact for the aligned axes too.
Joint i of the chain is joint i of the description (`Kinematics` checks the order).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from app.robots.fast_kinematics import _HEADER, JOINT_BLOCK, pack_chain
from app.robots.kinematics import Kinematics


class TorchToolPose(nn.Module):
    """`forward(q (B, dof) rad) -> (position (B, 3) m, rotation (B, 3, 3))` of the tool in the base frame."""

    def __init__(self, kin: Kinematics, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        params = pack_chain(kin.model, kin.tool_id)
        n = int(params[0])
        if n != kin.desc.dof:
            raise ValueError(f"the tool's chain has {n} joints, the robot {kin.desc.dof}")
        blocks = params[_HEADER:_HEADER + JOINT_BLOCK * n].reshape(n, JOINT_BLOCK)
        tool = params[_HEADER + JOINT_BLOCK * n:]

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)

        self.dof = n
        self.register_buffer("rotations", t(blocks[:, 2:11].reshape(n, 3, 3)))  # joint placements
        self.register_buffer("translations", t(blocks[:, 11:14]))
        axes = blocks[:, 14:17]
        x, y, z = axes[:, 0], axes[:, 1], axes[:, 2]
        k = np.zeros((n, 3, 3))  # the axis' cross-product matrix
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 0], k[:, 1, 2], k[:, 2, 0], k[:, 2, 1] = -z, y, z, -x, -y, x
        self.register_buffer("cross", t(k))
        self.register_buffer("cross2", t(k @ k))
        self.register_buffer("tool_rotation", t(tool[:9].reshape(3, 3)))
        self.register_buffer("tool_translation", t(tool[9:12]))

    def forward(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"expected (B, {self.dof}) joint angles, got {tuple(q.shape)}")
        b = q.shape[0]
        rot = torch.eye(3, dtype=q.dtype, device=q.device).expand(b, 3, 3)
        pos = torch.zeros(b, 3, dtype=q.dtype, device=q.device)
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        s, c = torch.sin(q), torch.cos(q)
        for i in range(self.dof):
            joint = eye + s[:, i, None, None] * self.cross[i] + (1.0 - c[:, i, None, None]) * self.cross2[i]
            pos = pos + rot @ self.translations[i]
            rot = rot @ self.rotations[i] @ joint
        pos = pos + rot @ self.tool_translation
        return pos, rot @ self.tool_rotation
