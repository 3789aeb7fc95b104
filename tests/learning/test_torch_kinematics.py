"""The torch forward kinematics is Pinocchio's tool pose (1e-6), batched and differentiable."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.learning.torch_kinematics import TorchToolPose


def test_tool_pose_equals_pinocchio(kin):
    fk = TorchToolPose(kin, dtype=torch.float64)
    lo, hi = kin.lower, kin.upper
    q = np.random.default_rng(0).uniform(np.maximum(lo, -2 * np.pi), np.minimum(hi, 2 * np.pi), size=(500, 7))
    pos, rot = fk(torch.from_numpy(q))
    for i in range(len(q)):
        ref = kin.tool_pose(q[i])
        assert np.abs(pos[i].numpy() - ref.translation).max() < 1e-6
        assert np.abs(rot[i].numpy() - ref.rotation).max() < 1e-6


def test_float32_is_close_and_gradients_match_finite_differences(kin):
    fk64, fk32 = TorchToolPose(kin, dtype=torch.float64), TorchToolPose(kin)
    q = torch.tensor([[0.3, 1.2, -0.4, -1.5, 0.7, -0.6, 0.2]], dtype=torch.float64, requires_grad=True)
    assert torch.allclose(fk32(q.detach().float())[0].double(), fk64(q)[0], atol=1e-5)
    pos, _ = fk64(q)
    pos.sum().backward()
    eps = 1e-6
    for j in range(7):
        dq = torch.zeros_like(q)
        dq[0, j] = eps
        fd = (fk64(q.detach() + dq)[0].sum() - fk64(q.detach() - dq)[0].sum()) / (2 * eps)
        assert float(q.grad[0, j]) == pytest.approx(float(fd), abs=1e-7)


def test_wrong_shape_is_refused(kin):
    with pytest.raises(ValueError, match=r"\(B, 7\)"):
        TorchToolPose(kin)(torch.zeros(3, 6))
