"""A servo loop in this process, ticked by the test on a stepped arm: its targets, events, replies and statuses."""

from __future__ import annotations

import numpy as np
import orjson

from app.core.config import Settings
from app.robots.sim import SimGen3
from app.robots.workcell import default_scene
from app.servo import channel
from app.servo.loop import TARGET_SEPARATOR, ServoLoop
from app.servo.messages import Event, Model, Reply, Status

RATE = 1000.0
PERIOD_NS = 1_000_000


class Run:
    """A loop ticking at `rate` on a stepped arm (default: SimGen3), the arm stepping `steps` per tick (its own
    steps: SimGen3 one per control step, MujocoGen3 1 ms physics steps)."""

    def __init__(self, model: Model | None, driver=None, rate: float = RATE, steps: int = 1, **settings) -> None:
        self.settings = Settings(viser=False, **settings)
        self.driver = driver or SimGen3(realtime=False, control_rate_hz=rate)
        self.rate, self.period_ns, self.steps = rate, round(1e9 / rate), steps
        self.loop = ServoLoop(self.settings, self.driver, default_scene(), rate, model=model)
        self.driver.connect()
        self.n = 0
        self.commands: list[np.ndarray] = []
        self.targets: list[dict] = []
        self.events: list[Event] = []
        self.replies: list[Reply] = []
        self.statuses: list[Status] = []

    def tick(self, late_ns: int = 0) -> None:
        due = (self.n + 1) * self.period_ns
        self.loop.tick(self.n, due, due + late_ns, late_ns)
        if hasattr(self.driver, "step"):
            self.driver.step(self.steps)
        self.commands.append(self.loop.safety.last_command)
        for kind, payload in self.loop.outbox:
            if kind == channel.TARGET:
                self.targets.append(orjson.loads(payload.partition(TARGET_SEPARATOR)[0]))
            elif isinstance(payload, Event):
                self.events.append(payload)
            elif isinstance(payload, Reply):
                self.replies.append(payload)
            elif isinstance(payload, Status):
                self.statuses.append(payload)
        self.loop.outbox.clear()
        self.n += 1

    def frame(self, seq: int, angles: list[float]) -> None:
        recv_ns = (self.n + 1) * self.period_ns - 100_000
        self.loop.frame(seq, recv_ns, None, np.array(angles, dtype=float))

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events]
