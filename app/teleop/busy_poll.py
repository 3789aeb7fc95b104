"""Optional busy-polling of the event loop while an operator streams (`embody serve --busy-poll`).

Why: on a machine whose CPU idles between frames (every 5 ms at 200 Hz), the frame that wakes it runs slowly:
caches are cold and, on a virtual or power-managed CPU, the core itself comes back slower. `python -m bench --only
hot_path` shows it in process (its last table): the service's entry point after a 5 ms gap slept or spun, and a
warm call right after it, both slower after sleeping. On the live socket (`python -m bench --only latency`, the
`--busy-poll` rows) the server-side time roughly halves at 1 kHz and the end-to-end p50 falls to the bare relay's.

What: while frames arrived within `hold_s`, the event loop runs with a zero select timeout (a task that yields
with `asyncio.sleep(0)`), so its thread never blocks: a frame is read within one loop iteration (a few us) by a
CPU that stayed awake. Each iteration also calls `sched_yield()`, so whatever else wants this CPU (a client on the
same machine, the training process, the Viser thread waiting for the GIL) runs first; without it the tail
latency grows (bench/RESULTS.md, latency). It costs one core at 100 % while an operator streams; `hold_s` after
the last frame the loop blocks normally again.

Spinning alone keeps the CPU awake but not its caches: whatever else runs on the machine evicts the hot path's
code and data within a millisecond or so (bench/RESULTS.md, the hot path's last table). So the spin is put to use:
given `rehearse` (the service's `TeleopService.rehearse`, with the prewarm on), the poller runs it every
`rehearse_every_s` while it spins, and the frame, whenever it comes, finds the hot path warm. A frame that arrives
during a rehearsal waits for it (a warm rehearsal takes tens of us); the period keeps that rare.

The spin needs a CPU to itself and leaves the others to everything else. Given `pause` (the service passes one
on a machine of two CPUs or fewer: "a training job is running, or a browser on this machine has the scene open"),
the poller does not spin while it says so and the loop blocks between frames as without `--busy-poll` (the
prewarm, if on, rehearses once per gap meanwhile): with the spin on one CPU and a retrain or a rendering browser on
the other nothing is left for the client, the scene or the OS, and the 2-core VM of bench/RESULTS.md then stalls a
waking process for ~100 ms now and then (bench/results/latency.notes.md, 2026-12-22; the same with no service at
all).

Off by default: a laptop running the demo should not keep a core busy. Real-time deployments do the same at the
OS level (C-states off, the `performance` governor, `isolcpus`); this is the part a process can do for itself,
with no privileges.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable
from typing import Final

#: Seconds after the last frame before the loop blocks again (a stream that pauses briefly keeps the CPU awake).
HOLD_S: Final[float] = 1.0
#: `os.sched_yield` where the OS has it (Linux, macOS); elsewhere the loop spins without yielding.
_sched_yield: Final[Callable[[], None]] = getattr(os, "sched_yield", lambda: None)
#: How often an idle poller checks whether frames resumed (s): the first frames of a stream run as without it.
IDLE_CHECK_S: Final[float] = 0.01
#: s between two rehearsals while spinning (measured on the live socket, bench/RESULTS.md: 0.15-0.7 ms all halve
#: the server-side time; 0.5 ms lowered the end-to-end p50 most).
REHEARSE_EVERY_S: Final[float] = 0.0005
#: Loop iterations between two reads of the stream's recency.
BATCH: Final[int] = 1000
#: The fewest CPUs on which the spin goes on while a training job runs or a browser renders the scene on the same
#: machine: one for the loop, one for that load, one for everything else (the service passes a `pause` below it).
MIN_CPUS_TO_SPIN_BESIDE_LOAD: Final[int] = 3


class BusyPoller:
    """Keeps the event loop spinning while `last_frame()` (a `time.perf_counter()` value or None) is recent and
    `pause()` (when given) is false, calling `rehearse()` (returns whether it ran) every `rehearse_every_s`
    meanwhile when given."""

    def __init__(self, last_frame: Callable[[], float | None], hold_s: float = HOLD_S,
                 rehearse: Callable[[], bool] | None = None, rehearse_every_s: float = REHEARSE_EVERY_S,
                 pause: Callable[[], bool] | None = None) -> None:
        self.last_frame = last_frame
        self.hold_s = hold_s
        self.rehearse = rehearse
        self.rehearse_every_s = rehearse_every_s
        self.pause = pause
        self.spins = 0  # loop iterations spent spinning (for tests and the health view)
        self.rehearsals = 0
        self.spinning = False
        self.paused = False  # frames are streaming but `pause()` holds the spin off
        self._rehearsal_due = 0.0  # perf_counter s

    async def run(self) -> None:
        while True:
            last = self.last_frame()
            streaming = last is not None and time.perf_counter() - last < self.hold_s
            self.paused = streaming and self.pause is not None and self.pause()
            if streaming and not self.paused:
                self.spinning = True
                await self._spin()
                self.spins += BATCH
            else:
                self.spinning = False
                await asyncio.sleep(IDLE_CHECK_S)

    async def _spin(self) -> None:
        rehearse, every, clock = self.rehearse, self.rehearse_every_s, time.perf_counter
        for _ in range(BATCH):
            await asyncio.sleep(0)  # one loop iteration: a zero-timeout select, then the ready callbacks
            _sched_yield()  # another runnable thread or process on this CPU goes first (the GIL too)
            if rehearse is not None and clock() >= self._rehearsal_due:
                self.rehearsals += rehearse()
                self._rehearsal_due = clock() + every

    def public(self) -> dict[str, bool | int]:
        return {"spinning": self.spinning, "rehearsals": self.rehearsals, "paused": self.paused}
