"""Rehearsing the hot path just before the next operator frame is due (`embody serve`, on by default; `--no-prewarm`).

Why: between two frames at 200 Hz the CPU does other work or sleeps for 5 ms, and whatever runs in that time
(the kernel, other processes, on a virtual machine the host and its other guests) evicts the hot path's code and
data from the caches. The frame that comes next then takes several times as long as one right after another:
`python -m bench --only hot_path` shows it in process (about 400 us after a 5 ms gap against 60-80 us back to
back on the AMD EPYC VM of bench/RESULTS.md), spinning the gap (`--busy-poll`) helps little, and running the
same work once shortly before the frame does: the frame then finds warm caches.

What: the service's `rehearse()` runs the frame's work on the last frame without sending, publishing or
changing anything (the safety filter and the collision guard on copies of their state; tests/teleop/
test_prewarm.py holds that a stream's targets are the same with rehearsals between its frames). This task
schedules it: from the recent frame times it takes the operator's period (the median interval) and rehearses
once per gap, `lead_s` before the next frame is due. The event loop's timers count whole milliseconds and fire
late, so the lead is set above that; a gap whose wake comes after its frame was due gets no rehearsal (`late`),
and a frame that comes while a rehearsal runs waits for it (`overlaps`).
Streams faster than `min_period_s` apart are left alone: their gaps are short enough to stay warm, and one
rehearsal per frame would double the work. It costs one rehearsal per frame (a few percent of a core at 200 Hz).
While the loop busy-polls (`--busy-poll`), the poller rehearses far more often and this task stands by
(`standby`).
"""

from __future__ import annotations

import asyncio
import statistics
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Final

#: s before the next frame is due that the rehearsal is scheduled: the loop's timers fire about a millisecond late
#: on average (measured: a 2.5 ms lead gives a median 1.4 ms between rehearsal and frame at 200 Hz).
LEAD_S: Final[float] = 0.0025
#: A rehearsal due within this many s runs at once: the loop's timers are no finer (uvloop's count whole ms).
TIMER_SLACK_S: Final[float] = 0.001
#: Streams with a shorter period (faster than 500 Hz) are not rehearsed.
MIN_PERIOD_S: Final[float] = 0.002
#: Rehearsals stop this long after the last frame (the stream has stopped).
HOLD_S: Final[float] = 1.0
#: How often an idle prewarmer checks whether frames arrive.
IDLE_CHECK_S: Final[float] = 0.05
#: Recent intervals the period is the median of.
PERIOD_WINDOW: Final[int] = 16


def period_of(times: Sequence[float]) -> float | None:
    """The median of the last `PERIOD_WINDOW` intervals of `times` (s, increasing); None with fewer than two
    intervals."""
    n = len(times)
    if n < 3:
        return None
    recent = [times[i] - times[i - 1] for i in range(max(1, n - PERIOD_WINDOW), n)]
    return statistics.median(recent)


class Prewarmer:
    """Calls `rehearse()` once per gap between frames, `lead_s` before the next is due.

    `times`: the recent frame receipt times (`time.perf_counter()`, increasing; the service's
    `SourceStatus` ring, appended by the hot path); `rehearse`: returns whether it ran; `standby`: true while
    something else keeps the hot path warm (no rehearsal is planned then)."""

    def __init__(self, times: Sequence[float], rehearse: Callable[[], bool], *, lead_s: float = LEAD_S,
                 min_period_s: float = MIN_PERIOD_S, hold_s: float = HOLD_S,
                 standby: Callable[[], bool] | None = None) -> None:
        self.times = times
        self.rehearse = rehearse
        self.standby = standby
        self.lead_s = lead_s
        self.min_period_s = min_period_s
        self.hold_s = hold_s
        self.rehearsals = 0
        self.overlaps = 0  # frames that arrived while a rehearsal ran
        self.late = 0  # gaps without a rehearsal: the loop woke after the frame was due
        self.period_s: float | None = None  # the stream's period when last planned
        self.leads: deque[float] = deque(maxlen=200)  # s from each rehearsal's start to the frame after it
        #: this gap's rehearsal: (the frame before it, its start, its end, whether it ran)
        self._pending: tuple[float, float, float, bool] | None = None

    def plan(self, now: float) -> float | None:
        """When the next rehearsal is due (perf_counter s; maybe already past), or None: no stream to rehearse
        for (too few frames, none within `hold_s`, a period under `min_period_s`) or this gap's is done."""
        times = self.times
        if len(times) < 3:
            return None
        last = times[-1]
        self._settle(last)
        if now - last > self.hold_s:
            return None
        period = period_of(times)
        self.period_s = period
        if period is None or period < self.min_period_s:
            return None
        if self._pending is not None and self._pending[0] == last:
            return None  # rehearsed in this gap already
        if self.standby is not None and self.standby():
            return None
        return last + period - self.lead_s

    def _settle(self, last: float) -> None:
        """Account for the last rehearsal once the frame after it arrived."""
        pending = self._pending
        if pending is None or pending[0] == last:
            return
        self._pending = None
        _, start, end, ran = pending
        if ran:
            self.leads.append(last - start)
            if last < end:
                self.overlaps += 1

    def wait(self, now: float) -> float:
        """s to sleep when `plan` gave None: until about when the next gap's rehearsal could be due."""
        period = self.period_s
        if not self.times or period is None or period < self.min_period_s or now - self.times[-1] > self.hold_s:
            return IDLE_CHECK_S
        return max(self.times[-1] + 2 * period - self.lead_s - now, period / 8)

    def run_once(self, now: float) -> float:
        """One step of the task: rehearse when due; returns how long to sleep before the next step."""
        due = self.plan(now)
        if due is None:
            return self.wait(now)
        if due - now > TIMER_SLACK_S:
            return due - now
        last = self.times[-1]
        if now > due + self.lead_s:  # woke past the frame's due time: rehearsing now would only delay it
            self.late += 1
            self._pending = (last, now, now, False)
            return self.wait(now)
        started = time.perf_counter()
        ran = self.rehearse()
        self.rehearsals += ran
        self._pending = (last, now, now + time.perf_counter() - started, ran)
        return self.wait(now)

    async def run(self) -> None:
        while True:
            await asyncio.sleep(self.run_once(time.perf_counter()))

    def public(self) -> dict[str, float | int | None]:
        leads = sorted(self.leads)
        return {"rehearsals": self.rehearsals, "late": self.late, "overlaps": self.overlaps,
                "period_ms": None if self.period_s is None else round(self.period_s * 1e3, 3),
                "lead_ms_p50": round(leads[len(leads) // 2] * 1e3, 3) if leads else None}
