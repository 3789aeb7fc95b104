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


class BusyPoller:
    """Keeps the event loop spinning while `last_frame()` (a `time.perf_counter()` value or None) is recent."""

    def __init__(self, last_frame: Callable[[], float | None], hold_s: float = HOLD_S) -> None:
        self.last_frame = last_frame
        self.hold_s = hold_s
        self.spins = 0  # loop iterations spent spinning (for tests and the health view)
        self.spinning = False

    async def run(self) -> None:
        while True:
            last = self.last_frame()
            if last is not None and time.perf_counter() - last < self.hold_s:
                self.spinning = True
                for _ in range(1000):  # re-read the clock every 1000 iterations, not every one
                    await asyncio.sleep(0)  # one loop iteration: a zero-timeout select, then the ready callbacks
                    _sched_yield()  # another runnable thread or process on this CPU goes first (the GIL too)
                self.spins += 1000
            else:
                self.spinning = False
                await asyncio.sleep(IDLE_CHECK_S)
