"""Joints on a ROS 2 link: found by name in each message, and continuous joints unwrapped.

A `sensor_msgs/JointState` names its joints; the order is the publisher's (joint_state_broadcaster follows
its state interfaces, a gripper's joint may sit among the arm's). `JointMap` finds the arm's joints by name in
every message, never by position, and refuses a message that lacks one of them or whose arrays do not match
its names.

Joints that turn without limit (the Gen3's 1, 3, 5 and 7, `RobotDescription.continuous`) are reported by
Kortex's hardware interface wrapped to (-pi, pi]. `unwrap` brings each one onto the branch of a reference
(the last command sent, else the previous measurement), so a joint passing through pi reads 3.2 rather than
-3.08, and no command built from it jumps by 2 pi. The stand-in robot (`app.robots.ros2_standin`) reports its
continuous joints through `wrap_pi`, as Kortex does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_pi(x: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi] (pi stays pi, -pi becomes pi)."""
    return math.pi - np.mod(math.pi - np.asarray(x, dtype=float), TWO_PI)


def unwrap(measured: np.ndarray, reference: np.ndarray, continuous: np.ndarray) -> np.ndarray:
    """`measured` with each continuous joint moved by whole turns to within pi of `reference`."""
    out = np.array(measured, dtype=float)
    out[continuous] = reference[continuous] + wrap_pi(out[continuous] - reference[continuous])
    return out


@dataclass(frozen=True)
class MeasuredJoints:
    """The arm's joints out of one JointState, in the description's order."""

    position: np.ndarray  # (dof,) rad, as published (continuous joints possibly wrapped)
    velocity: np.ndarray | None  # (dof,) rad/s (None: the message had none)
    effort: np.ndarray | None  # (dof,) N m (None: the message had none)


class BadJointState(ValueError):
    """A JointState the arm cannot use (the message says why)."""


@dataclass
class JointMap:
    """The arm's joint names on the wire, and where each sits in the messages seen so far (cached by layout)."""

    names: tuple[str, ...]
    _layouts: dict[tuple[str, ...], tuple[int, ...]] = field(default_factory=dict, repr=False)

    def indices(self, msg_names: Sequence[str]) -> tuple[int, ...]:
        """The position of each of the arm's joints in `msg_names` (`BadJointState` if one is missing)."""
        key = tuple(msg_names)
        found = self._layouts.get(key)
        if found is None:
            where = {n: i for i, n in enumerate(key)}
            missing = [n for n in self.names if n not in where]
            if missing:
                raise BadJointState(f"joints {', '.join(missing)} missing from a JointState naming "
                                    f"{', '.join(key) or 'no joints'}")
            if len(where) != len(key):
                raise BadJointState(f"a JointState names a joint twice: {', '.join(key)}")
            found = self._layouts[key] = tuple(where[n] for n in self.names)
            if len(self._layouts) > 16:  # a publisher that changes its layout every message: keep a few
                self._layouts.pop(next(iter(self._layouts)))
        return found

    def pick(self, msg_names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
             effort: Sequence[float]) -> MeasuredJoints:
        """The arm's joints from a JointState's arrays (each empty or one value per name)."""
        n = len(msg_names)
        for what, values in (("position", position), ("velocity", velocity), ("effort", effort)):
            if len(values) not in (0, n) or (what == "position" and len(values) != n):
                raise BadJointState(f"a JointState with {n} names has {len(values)} {what} values")
        idx = self.indices(msg_names)
        q = [position[i] for i in idx]  # a few values: list work beats numpy's per-call cost
        if not all(map(math.isfinite, q)):
            raise BadJointState(f"a JointState has non-finite positions for {self._bad(q)}")
        dq = [v if math.isfinite(v) else 0.0 for v in (velocity[i] for i in idx)] if len(velocity) else None
        tau = np.array([effort[i] for i in idx], dtype=float) if len(effort) else None
        return MeasuredJoints(np.array(q, dtype=float), None if dq is None else np.array(dq, dtype=float), tau)

    def _bad(self, q: Sequence[float]) -> str:
        return ", ".join(n for n, v in zip(self.names, q, strict=True) if not math.isfinite(v))
