"""The web process's view of the servo loop's arm: what its last `Status` (and its events since) said.

The routes, the console, health, the recordings' state samples and the demonstrations read it; the servo loop's
process owns the real state (app/servo/loop.py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.servo.messages import Status


@dataclass
class ArmView:
    """The servo loop's state as its last `Status` (and its events since) said: what the routes, the console
    and health read. Empty until the loop's first status."""

    armed: bool = False
    estopped: bool = False
    estop_reason: str = ""
    holding: bool = False
    ready: bool = False
    last_command: np.ndarray | None = None
    measured: dict[str, Any] = field(default_factory=dict)
    q_target: list[float] | None = None
    link: dict[str, Any] | None = None
    status: Status | None = None

    def update(self, st: Status) -> None:
        self.status = st
        self.armed, self.estopped, self.estop_reason = st.armed, st.estopped, st.estop_reason
        self.holding, self.ready, self.link = st.holding, st.ready, st.link
        self.last_command = np.array(st.last_command) if st.last_command else None
        if st.measured:
            self.measured, self.q_target = st.measured, list(st.q_target)
