"""A simulated participant of the reach experiment, closing the loop on what they see.

The person never sees the robot's joints, only the tool. Each tick (at their sensor's rate) they look at the
tool pose as it was one reaction lag ago, compare it with the target (the tip at the centre of the target area,
the tool perpendicular to the surface) and move their own arm to reduce the error. How they expect their arm to
move the tool is their own notion of the correspondence (their profile's `Correspondence`, learned in the ten
minutes of familiarisation the paper gives): a damped-least-squares step through the numerical Jacobian of
"tool pose as I believe my arm sets it". Where that belief differs from what the model actually does, the visual
feedback corrects it, as it does for a person. Their arm's range limits, a top speed, tremor and sensor noise
apply; the service only ever sees the 12 angles.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from app.console.targets import Target
from app.operator.model import NEUTRAL_ROBOT_DEG, human_to_robot
from app.operator.profiles import OperatorProfile
from app.robots.kinematics import Kinematics


@dataclass(frozen=True)
class ReachStyle:
    """How the simulated person moves (the same for everyone; the profiles differ in the rest)."""

    position_gain: float = 2.0  # 1/s: the fraction of the seen error corrected per second
    orientation_weight: float = 0.15  # m per unit of axis error: how much they care about perpendicularity
    max_speed_deg_s: float = 60.0  # top angular speed of any arm angle
    push_through_m: float = 0.015  # they aim this far behind the surface, so the tip touches it
    damping: float = 0.05


class SimulatedParticipant:
    def __init__(self, profile: OperatorProfile, kin: Kinematics, rng: np.random.Generator,
                 style: ReachStyle = ReachStyle()) -> None:
        self.profile, self.kin, self.rng, self.style = profile, kin, rng, style
        self.corr = profile.correspondence
        self.start_angles = profile.pose(np.deg2rad(NEUTRAL_ROBOT_DEG))
        self.angles = self.start_angles.copy()
        self.lag_s = max(0.05, profile.lag_s + profile.lag_jitter_s * rng.standard_normal())
        self._seen: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=2000)
        self._phase = rng.uniform(0, 2 * np.pi, 12)

    def reset(self) -> None:
        self.angles = self.start_angles.copy()

    # -- perception ------------------------------------------------------------------------------------------
    def observe(self, t: float, xyz: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """A tool pose the robot reported at time t (the person sees it `lag_s` later)."""
        w, x, y, z = quat_wxyz
        self._seen.append((t, np.asarray(xyz, dtype=float), pin.Quaternion(w, x, y, z).toRotationMatrix()))

    def seen_at(self, now: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The newest pose at least one reaction lag old."""
        for t, xyz, rot in reversed(self._seen):
            if t <= now - self.lag_s:
                return xyz, rot
        return None

    # -- the person's belief of how their arm moves the tool ---------------------------------------------------
    def believed_tool(self, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = human_to_robot(angles, self.corr)
        pose = self.kin.tool_pose(q)
        return pose.translation.copy(), pose.rotation[:, 2].copy()

    def _jacobian(self, angles: np.ndarray, eps: float = 0.5) -> np.ndarray:
        p0, z0 = self.believed_tool(angles)
        jac = np.zeros((6, 12))
        for i in range(12):
            a = angles.copy()
            a[i] += eps
            p, z = self.believed_tool(a)
            jac[:3, i] = (p - p0) / eps
            jac[3:, i] = (z - z0) / eps * self.style.orientation_weight
        return jac

    # -- acting -------------------------------------------------------------------------------------------------
    def step(self, now: float, dt: float, target: Target) -> np.ndarray:
        """Update the arm from what is seen and return the angles the sensors report (tremor, noise)."""
        seen = self.seen_at(now)
        if seen is not None:
            xyz, rot = seen
            aim = target.centre - self.style.push_through_m * target.normal
            e = np.concatenate([aim - xyz, (-target.normal - rot[:, 2]) * self.style.orientation_weight])
            jac = self._jacobian(self.angles)
            jjt = jac @ jac.T + self.style.damping**2 * np.eye(6)
            delta = jac.T @ np.linalg.solve(jjt, e) * min(1.0, self.style.position_gain * dt)
            limit = self.style.max_speed_deg_s * dt
            delta = np.clip(delta, -limit, limit)
            self.angles = np.clip(self.profile.saturate(self.angles + delta), self.profile.range_low,
                                  self.profile.range_high)
        freq = self.profile.tremor_hz
        tremor = self.profile.tremor_deg * np.sin(2 * np.pi * freq * now + self._phase)
        noisy = self.angles + tremor + self.profile.noise_deg * self.rng.standard_normal(12)
        return np.clip(noisy, self.profile.range_low, self.profile.range_high)
