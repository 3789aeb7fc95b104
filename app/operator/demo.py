"""A simulated operator for `embody serve --demo`: a profile performing the 86 actions in an endless loop.

The robot motion of every action is planned (start -> target -> start), joined by planned transfers between
actions and wrapped so the loop starts and ends at the experiment's start pose; the profile mimics the whole
loop once, at construction (well under a second). `frames()` then replays that recording forever, so a frame
costs a list lookup, and the clock keeps counting across loops.

    demo = DemoOperator(profile=1, seed=0)
    for t, angles in demo.frames():   # t in s from 0, angles (12,) deg in app.operator.angles order
        ...
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence

import numpy as np

from app.operator.actions import ACTIONS, Action, get_action, plan_through
from app.operator.model import NEUTRAL_ROBOT_DEG
from app.operator.profiles import get_profile

#: Rate (Hz) of the planned robot motion that the person follows (finer than any sensor rate used).
PLAN_RATE_HZ = 200.0
#: Extra rest at the loop's end, so even the slowest profile is back at the start pose when the loop wraps.
SETTLE_S = 1.5


class DemoOperator:
    """One profile's recording of the actions, looped. Not tied to wall-clock time: the caller paces it."""

    def __init__(self, profile: int = 1, seed: int = 0, rate_hz: float = 60.0,
                 actions: Sequence[str] | None = None) -> None:
        if not 1.0 <= rate_hz <= 1000.0:
            raise ValueError(f"rate_hz must lie in [1, 1000], got {rate_hz}")
        base = get_profile(profile)
        jitter = min(base.jitter_s, 0.2 / rate_hz)
        self.profile = dataclasses.replace(base, rate_hz=float(rate_hz), jitter_s=jitter)
        self.rate_hz = float(rate_hz)
        self.actions: tuple[Action, ...] = ACTIONS if actions is None else tuple(get_action(n) for n in actions)
        if not self.actions:
            raise ValueError("a demo needs at least one action")
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(self.actions))
        self.order = tuple(self.actions[i].name for i in order)

        # The robot's loop: start pose -> each action's via points -> start pose, stopping at every via point.
        start = np.deg2rad(NEUTRAL_ROBOT_DEG)
        via = [start]
        for i in order:
            via.extend(self.actions[i].via_rad)
        via.append(start)
        via_arr = np.array(via)
        keep = np.r_[True, np.any(np.abs(np.diff(via_arr, axis=0)) > 1e-9, axis=1)]  # drop repeated via points
        t_robot, q_robot = plan_through(via_arr[keep], PLAN_RATE_HZ)
        hold = np.repeat(q_robot[-1:], round(SETTLE_S * PLAN_RATE_HZ), axis=0)
        q_robot = np.concatenate([q_robot, hold])
        t_robot = np.arange(len(q_robot)) / PLAN_RATE_HZ
        self.robot_t, self.robot_q = t_robot, q_robot
        self.duration_s = float(t_robot[-1])

        t_h, angles = self.profile.mimic(t_robot, q_robot, rng)
        inside = (t_h >= 0.0) & (t_h < self.duration_s)
        self._t = t_h[inside]
        self._angles = angles[inside].astype(np.float64)
        self._angles.flags.writeable = False

    @property
    def frame_count(self) -> int:
        """Frames in one loop."""
        return len(self._t)

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        """Endless `(t_seconds, angles_deg (12,))`, t increasing across loops; the arrays are read-only views."""
        loop = 0
        while True:
            offset = loop * self.duration_s
            for t, row in zip(self._t, self._angles, strict=True):
                yield offset + float(t), row
            loop += 1
