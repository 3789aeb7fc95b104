"""Error measures of predicted robot configurations against true ones (joints, tool position, orientation)."""

from __future__ import annotations

from typing import Any

import numpy as np

#: |J6| below this (deg) is a straight wrist, where J5/J7 cannot be told apart (see pipeline_errors).
STRAIGHT_WRIST_DEG = 5.0


def wrapped_deg(a_rad: np.ndarray, b_rad: np.ndarray) -> np.ndarray:
    """|a - b| in degrees, wrapped into [0, 180]."""
    d = np.rad2deg(np.asarray(a_rad, dtype=float) - np.asarray(b_rad, dtype=float))
    return np.abs((d + 180.0) % 360.0 - 180.0)


def tool_errors(kin: Any, q_true: np.ndarray, q_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position error cm (N,), cosine similarity of the tool approach axes (N,))."""
    pos = np.empty(len(q_true))
    cos = np.empty(len(q_true))
    for i, (a, b) in enumerate(zip(q_true, q_pred, strict=True)):
        pa, pb = kin.tool_pose(a), kin.tool_pose(b)
        pos[i] = 100.0 * np.linalg.norm(pa.translation - pb.translation)
        cos[i] = float(pa.rotation[:, 2] @ pb.rotation[:, 2])
    return pos, cos


def pipeline_errors(kin: Any, q_true: np.ndarray, q_pred: np.ndarray) -> dict[str, Any]:
    """Joint, tool-position and orientation errors of predicted against true configurations.

    Also the joint MAE on frames with a bent wrist (|J6| >= 5 deg): with a straight wrist J5 and J7 are coaxial
    and the operator's angles cannot tell how the robot splits their sum (docs/operator_model.md), so there a
    large J5/J7 error that keeps the sum costs no tool error.
    """
    joint = wrapped_deg(q_pred, q_true)
    pos, cos = tool_errors(kin, q_true, q_pred)
    bent = np.abs(np.rad2deg(q_true[:, 5])) >= STRAIGHT_WRIST_DEG
    roll = wrapped_deg(q_pred[:, 4] + q_pred[:, 6], q_true[:, 4] + q_true[:, 6])  # J5 + J7: the forearm roll
    return {"roll_mae_deg": float(roll.mean()), "frames": len(q_true), "joint_mae_deg": joint.mean(0).tolist(),
            "joint_mae_mean_deg": float(joint.mean()),
            "joint_mae_mean_bent_wrist_deg": float(joint[bent].mean()) if bent.any() else float("nan"),
            "straight_wrist_fraction": float(1.0 - bent.mean()),
            "tool_cm_median": float(np.median(pos)), "tool_cm_mean": float(pos.mean()),
            "tool_cm_p95": float(np.percentile(pos, 95)), "cos_mean": float(cos.mean()), "cos_min": float(cos.min())}
