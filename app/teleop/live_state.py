"""The latest state of the teleoperation, for readers that run at their own pace (the Viser scene, REST).

The hot path replaces one immutable `Snapshot` per frame (a single reference assignment, atomic under the GIL);
readers take the reference and never lock the hot path. Recent latencies and tool positions are kept in
bounded rings for the console's plot and trail.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


class Snapshot(NamedTuple):
    """Immutable; a NamedTuple because the hot path builds one per frame (a frozen dataclass costs several
    times as much to construct)."""

    t: float = 0.0  # s, time.perf_counter() of the last target
    seq: int = -1
    angles: np.ndarray | None = None  # (12,) deg, the last accepted operator frame
    q: np.ndarray | None = None  # (7,) rad, sent after the safety filter
    q_raw: np.ndarray | None = None  # (7,) rad, the model's output
    tool_xyz: np.ndarray | None = None
    safety: tuple[str, ...] = ()
    out_of_range: dict[str, float] = {}  # the target's angles beyond the model's range (never mutated)
    q_measured: np.ndarray | None = None  # (7,) rad, the arm as measured when the target was sent


@dataclass
class SourceStatus:
    connected: bool = False
    name: str | None = None
    since: float | None = None
    frames: int = 0
    errors: int = 0
    last_error: str | None = None
    last_frame_t: float | None = None  # perf_counter
    #: the receipt times of the recent frames (perf_counter, increasing): the stream's rate
    times: deque[float] = field(default_factory=lambda: deque(maxlen=120))

    def frame(self, t: float) -> None:
        self.frames += 1
        self.last_frame_t = t
        self.times.append(t)

    def rate_hz(self) -> float:
        times = self.times
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def age_s(self, now: float | None = None) -> float | None:
        if self.last_frame_t is None:
            return None
        return (time.perf_counter() if now is None else now) - self.last_frame_t

    def public(self) -> dict:
        return {"connected": self.connected, "name": self.name, "frames": self.frames, "errors": self.errors,
                "last_error": self.last_error, "rate_hz": round(self.rate_hz(), 1),
                "last_frame_age_s": None if self.age_s() is None else round(self.age_s(), 3)}


class LiveState:
    def __init__(self, history: int = 600) -> None:
        self.snapshot = Snapshot()
        self.source = SourceStatus()
        self.latency_us: deque[int] = deque(maxlen=history)
        self.trail: deque[np.ndarray] = deque(maxlen=history)
        self.events: deque[dict] = deque(maxlen=100)
