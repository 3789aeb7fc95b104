"""The servo loop's clock: ticks at a fixed rate on absolute due times, and how late each one ran.

Tick `n` is due at `start + n * period` (never "period after the last one", so lateness never accumulates into
drift). The loop sleeps until the tick is due (`time.sleep` sleeps on an absolute monotonic deadline on Linux,
and never spins). A tick that runs more than a whole period late skips the ticks it missed instead of running
them back to back (an arm must not get a burst of commands after a stall); those are counted as overruns.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np


class Ticker:
    def __init__(self, rate_hz: float, window_s: float = 10.0) -> None:
        if not rate_hz > 0:
            raise ValueError(f"the servo rate must be positive, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self.period_ns = round(1e9 / rate_hz)
        self.tick = 0
        self.overruns = 0
        self._start_ns = 0
        self._lateness: deque[int] = deque(maxlen=max(16, int(window_s * rate_hz)))

    @property
    def period_s(self) -> float:
        return self.period_ns * 1e-9

    def start(self, now_ns: int | None = None) -> None:
        self._start_ns = time.perf_counter_ns() if now_ns is None else now_ns
        self.tick = 0

    def due_ns(self, tick: int | None = None) -> int:
        return self._start_ns + (self.tick if tick is None else tick) * self.period_ns

    def wait(self) -> tuple[int, int, int, int]:
        """Sleep until the next tick is due; (its number, its due time, now, how late it runs) in
        perf_counter_ns. After a stall of a period or more the tick run is the one due now, and its lateness is
        the stall's (counted against the tick that was due)."""
        due = self.due_ns()
        now = time.perf_counter_ns()
        if due > now:
            time.sleep((due - now) * 1e-9)
            now = time.perf_counter_ns()
        late = now - due
        self._lateness.append(late)
        if late >= self.period_ns:  # a stall: skip to the tick due now
            skipped = late // self.period_ns
            self.overruns += skipped
            self.tick += skipped
            due = self.due_ns()
        return self.tick, due, now, late

    def advance(self) -> None:
        self.tick += 1

    def lateness_us(self) -> dict[str, float]:
        """p50, p99 and max of the recent ticks' lateness (us)."""
        if not self._lateness:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        a = np.fromiter(self._lateness, dtype=np.int64, count=len(self._lateness)) / 1000.0
        p50, p99 = np.percentile(a, (50, 99))
        return {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "max": round(float(a.max()), 1)}
