"""A simulated participant of the reach experiment, closing the loop on what they see.

The person never sees the robot's joints, only the tool. Each tick (at their sensor's rate) they look at the
tool pose as it was one reaction lag ago, compare it with the target (the tip at the centre of the target area,
the tool perpendicular to the surface) and move their arm to reduce the error.

What they move is their arm as they learned to mimic the robot in the ten minutes of familiarisation the paper
gives: an intended robot posture `q_intent` that their body shows as arm angles through their own profile
(`profile.pose`: their gains, offsets, shoulder girdle and trunk). They steer that posture with a damped
least-squares step through the arm's tool Jacobian — how they have learned the robot's tool moves when they
move "its" joints. What the model actually makes of their angles differs from that intent (more so the further
the person is from profile 1, whose recordings trained it); the visual feedback corrects it, as it does for a
person. Their arm's range, a top speed, tremor and sensor noise apply; the service only ever sees the 12 angles.

They first bring the tip to a point in front of the target's centre, then move in along the surface normal
until the tip touches the surface.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from app.console.targets import Target
from app.operator.model import NEUTRAL_ROBOT_DEG
from app.operator.profiles import OperatorProfile
from app.robots.kinematics import Kinematics


@dataclass(frozen=True)
class ReachStyle:
    """How the simulated person moves (the same for everyone; the profiles differ in the rest)."""

    position_gain: float = 2.0  # 1/s: the fraction of the seen error corrected per second
    orientation_gain: float = 0.3  # m per rad of axis error: how much they care about perpendicularity
    max_speed_deg_s: float = 45.0  # top speed of the intended posture's joints
    standoff_m: float = 0.06  # first they bring the tip this far in front of the target's centre...
    ready_m: float = 0.03  # ...until it is this close to that point (or `approach_s` has passed)...
    approach_s: float = 8.0
    push_through_m: float = 0.02  # ...then they move in along the normal, aiming this far behind the surface
    damping: float = 0.05
    #: How far (rad) beyond the training ranges the intended posture may go: people exaggerate a motion the
    #: robot does not follow far enough (their arm's range still bounds the angles they show).
    exaggeration: float = 0.0


class SimulatedParticipant:
    def __init__(self, profile: OperatorProfile, kin: Kinematics, rng: np.random.Generator,
                 style: ReachStyle = ReachStyle()) -> None:
        self.profile, self.kin, self.rng, self.style = profile, kin, rng, style
        self.start_q = np.deg2rad(NEUTRAL_ROBOT_DEG)
        lo, hi = kin.desc.training_bounds()
        self.lower, self.upper = lo - style.exaggeration, hi + style.exaggeration
        self.q_intent = self.start_q.copy()
        self.lag_s = max(0.05, profile.lag_s + profile.lag_jitter_s * rng.standard_normal())
        self._seen: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=2000)
        self._phase = rng.uniform(0, 2 * np.pi, 12)
        self.approaching = True
        self._target_since: float | None = None

    @property
    def start_angles(self) -> np.ndarray:
        return self.profile.pose(self.start_q)

    @property
    def angles(self) -> np.ndarray:
        """The arm angles the person holds now (no tremor, no noise)."""
        return self.profile.pose(self.q_intent)

    def reset(self) -> None:
        self.q_intent = self.start_q.copy()
        self.new_target()

    def new_target(self) -> None:
        self.approaching = True
        self._target_since = None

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

    # -- acting -------------------------------------------------------------------------------------------------
    def step(self, now: float, dt: float, target: Target) -> np.ndarray:
        """Update the arm from what is seen and return the angles the sensors report (tremor, noise)."""
        seen = self.seen_at(now)
        if self._target_since is None:
            self._target_since = now
        if seen is not None:
            xyz, rot = seen
            standoff = target.centre + self.style.standoff_m * target.normal
            if self.approaching and (np.linalg.norm(xyz - standoff) < self.style.ready_m
                                     or now - self._target_since > self.style.approach_s):
                self.approaching = False
            aim = standoff if self.approaching else target.centre - self.style.push_through_m * target.normal
            axis_error = np.cross(rot[:, 2], -target.normal)  # rotate the tool's z onto the inward normal
            e = np.concatenate([aim - xyz, self.style.orientation_gain * axis_error])
            jac = self.kin.tool_jacobian(self.q_intent, reference="world")
            jac = np.vstack([jac[:3], self.style.orientation_gain * jac[3:]])
            jjt = jac @ jac.T + self.style.damping**2 * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, e) * min(1.0, self.style.position_gain * dt)
            limit = np.deg2rad(self.style.max_speed_deg_s) * dt
            self.q_intent = np.clip(self.q_intent + np.clip(dq, -limit, limit), self.lower, self.upper)
        angles = self.profile.pose(self.q_intent)
        tremor = self.profile.tremor_deg * np.sin(2 * np.pi * self.profile.tremor_hz * now + self._phase)
        noisy = angles + tremor + self.profile.noise_deg * self.rng.standard_normal(12)
        return np.clip(noisy, self.profile.range_low, self.profile.range_high)
