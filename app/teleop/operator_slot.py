"""One operator drives the robot at a time.

A second `/ws/operator` connection is refused (and told how to take over); it takes over only when it sends
`{"type": "hello", "takeover": true}`, and the one it replaces is told and closed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import count
from typing import Any


@dataclass(eq=False)
class OperatorConnection:
    websocket: Any
    name: str
    id: int = field(default_factory=count(1).__next__)


class OperatorSlot:
    def __init__(self) -> None:
        self.current: OperatorConnection | None = None

    def try_acquire(self, conn: OperatorConnection) -> bool:
        if self.current is None or self.current is conn:
            self.current = conn
            return True
        return False

    def take_over(self, conn: OperatorConnection) -> OperatorConnection | None:
        """Make `conn` the operator; returns the one it replaced."""
        previous = self.current if self.current is not conn else None
        self.current = conn
        return previous

    def release(self, conn: OperatorConnection) -> bool:
        if self.current is conn:
            self.current = None
            return True
        return False

    def is_active(self, conn: OperatorConnection) -> bool:
        return self.current is conn
