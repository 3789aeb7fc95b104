"""Forward kinematics, the tool-frame Jacobian and damped-least-squares IK, over Pinocchio.

One `Kinematics` per robot description. Poses are `pin.SE3` (rotation matrix + translation in metres, in the
base frame); joint vectors are radians in the description's joint order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from app.core.errors import EmbodyError
from app.robots.description import RobotDescription
from app.robots.urdf_model import reduced_model


class UnknownFrameError(EmbodyError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray  # (dof,) rad
    success: bool
    position_error: float  # m
    orientation_error: float  # rad (angle of the residual rotation)
    iterations: int


class Kinematics:
    """Kinematics of one arm. Not thread-safe (one `pin.Data`): give each thread its own instance."""

    def __init__(self, desc: RobotDescription) -> None:
        self.desc = desc
        self.model = reduced_model(desc.urdf_path, desc.joint_names, desc.locked_joints)
        if self.model.nq != desc.dof:
            raise EmbodyError(f"{desc.name}: URDF gives {self.model.nq} position variables, expected {desc.dof}")
        names = [self.model.names[j] for j in range(1, self.model.njoints)]
        if tuple(names) != desc.joint_names:
            raise EmbodyError(f"{desc.name}: URDF joint order {names} differs from {list(desc.joint_names)}")
        self.data = self.model.createData()
        self.tool_id = self.frame_id(desc.tool_frame)
        self.lower, self.upper = desc.limits()
        self.link_frames: tuple[str, ...] = tuple(
            f.name for f in self.model.frames if f.type == pin.FrameType.BODY
        )

    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            valid = ", ".join(f.name for f in self.model.frames if f.type == pin.FrameType.BODY)
            raise UnknownFrameError(f"unknown frame {name!r}; frames: {valid}")
        return self.model.getFrameId(name)

    # -- forward kinematics ------------------------------------------------------------------------------------
    def tool_pose(self, q: np.ndarray) -> pin.SE3:
        """The tool frame in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.SE3(self.data.oMf[self.tool_id])

    def link_poses(self, q: np.ndarray) -> dict[str, pin.SE3]:
        """Every link frame in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return {name: pin.SE3(self.data.oMf[self.model.getFrameId(name)]) for name in self.link_frames}

    def tool_position(self, q: np.ndarray) -> np.ndarray:
        return self.tool_pose(q).translation.copy()

    # -- differential kinematics --------------------------------------------------------------------------------
    def tool_jacobian(self, q: np.ndarray, reference: str = "local") -> np.ndarray:
        """(6, dof) Jacobian of the tool frame: linear rows first, then angular.

        `reference="local"`: the twist expressed in the tool frame (the default, the tool-frame Jacobian);
        `"world"`: expressed in axes aligned with the base frame, at the tool origin.
        """
        rf = {"local": pin.LOCAL, "world": pin.LOCAL_WORLD_ALIGNED}[reference]
        q = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self.tool_id, rf).copy()

    # -- inverse kinematics ---------------------------------------------------------------------------------------
    def ik(
        self,
        target: pin.SE3,
        q0: np.ndarray,
        *,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
        posture: np.ndarray | None = None,
        posture_gain: float = 0.05,
        damping: float = 1e-3,
        max_iterations: int = 200,
        position_tolerance: float = 1e-4,
        orientation_tolerance: float = 1e-3,
        max_step: float = 0.3,
    ) -> IKResult:
        """Damped-least-squares IK with joint limits and a null-space posture term.

        The 6-D residual `log6(M(q)^-1 target)` is driven to zero with
        `dq = J^T (J J^T + lambda^2 I)^-1 e + (I - J^+ J) k (posture - q)`, the step clipped to `max_step` and the
        result clipped to `[lower, upper]` (the description's limits unless given). The posture term uses the
        arm's redundancy to stay near `posture` (default: the middle of the bounds) without moving the tool.
        """
        lo = self.lower if lower is None else np.asarray(lower, dtype=float)
        hi = self.upper if upper is None else np.asarray(upper, dtype=float)
        rest = (lo + hi) / 2.0 if posture is None else np.asarray(posture, dtype=float)
        q = np.clip(np.asarray(q0, dtype=float).copy(), lo, hi)
        eye = np.eye(self.desc.dof)
        target_inv = target.inverse()
        pos_err = ori_err = np.inf
        for it in range(max_iterations + 1):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[self.tool_id]
            residual = current.actInv(target)  # target seen from the current tool frame
            err = pin.log6(residual).vector
            pos_err = float(np.linalg.norm((target_inv * current).translation))
            ori_err = float(np.linalg.norm(err[3:]))
            if pos_err < position_tolerance and ori_err < orientation_tolerance:
                return IKResult(q, True, pos_err, ori_err, it)
            if it == max_iterations:
                break
            pin.computeJointJacobians(self.model, self.data, q)
            jac = pin.getFrameJacobian(self.model, self.data, self.tool_id, pin.LOCAL)
            jac = pin.Jlog6(residual) @ jac
            jjt = jac @ jac.T + (damping**2) * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, err)
            j_pinv = jac.T @ np.linalg.inv(jjt)
            dq += (eye - j_pinv @ jac) @ (posture_gain * (rest - q))
            norm = np.linalg.norm(dq)
            if norm > max_step:
                dq *= max_step / norm
            q = np.clip(q + dq, lo, hi)
        return IKResult(q, False, pos_err, ori_err, max_iterations)

    def ik_with_restarts(
        self,
        target: pin.SE3,
        q0: np.ndarray,
        rng: np.random.Generator,
        *,
        restarts: int = 8,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
        **kwargs: float,
    ) -> IKResult:
        """`ik` from `q0`, then from random configurations inside the bounds until one converges."""
        lo = self.lower if lower is None else np.asarray(lower)
        hi = self.upper if upper is None else np.asarray(upper)
        best = self.ik(target, q0, lower=lo, upper=hi, **kwargs)
        for _ in range(restarts):
            if best.success:
                break
            trial = self.ik(target, rng.uniform(lo, hi), lower=lo, upper=hi, **kwargs)
            if trial.success or trial.position_error < best.position_error:
                best = trial
        return best


def pose_errors(a: pin.SE3, b: pin.SE3) -> tuple[float, float]:
    """(position error in m, orientation error in rad) between two poses."""
    return (
        float(np.linalg.norm(a.translation - b.translation)),
        float(np.linalg.norm(pin.log3(a.rotation.T @ b.rotation))),
    )


def rpy_pose(xyz: np.ndarray, rpy: np.ndarray) -> pin.SE3:
    """An SE3 from position and fixed-axis roll-pitch-yaw (rad)."""
    return pin.SE3(pin.rpy.rpyToMatrix(*np.asarray(rpy, dtype=float)), np.asarray(xyz, dtype=float))
