"""The Pinocchio model of an arm's URDF reduced to the joints the teleoperation drives (the others locked)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import pinocchio as pin


def reduced_model(urdf_path: Path, joint_names: Sequence[str], locked_joints: Mapping[str, float]) -> pin.Model:
    """The URDF's model with every joint not in `joint_names` locked (at `locked_joints`' value, else neutral)."""
    full = pin.buildModelFromUrdf(str(urdf_path))
    keep = set(joint_names)
    lock_ids = [jid for jid in range(1, full.njoints) if full.names[jid] not in keep]
    if not lock_ids:
        return full
    q_ref = pin.neutral(full)
    for name, value in locked_joints.items():
        if full.existJointName(name):
            q_ref[full.joints[full.getJointId(name)].idx_q] = value
    return pin.buildReducedModel(full, lock_ids, q_ref)
