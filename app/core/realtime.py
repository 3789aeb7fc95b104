"""Real-time priority for the servo loop's process (on by default; `--no-realtime` opts out).

`raise_process()`, called on the loop's thread once everything is built and loaded, asks Linux for the first of
these that it grants, for that thread and every other thread of the process but the ones excluded:

1. `SCHED_FIFO` at `FIFO_PRIORITY` (needs root, `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` >= that priority, e.g.
   `ulimit -r 10` / `@realtime - rtprio 10` in limits.conf): the loop runs before every ordinary thread the
   moment its tick is due, so a browser rendering the scene or a retrain no longer delays it;
2. nice `NICE_VALUE` (needs `CAP_SYS_NICE` or an `RLIMIT_NICE`, `ulimit -e 30`): a larger share of the CPU, but
   still time-shared with everything else.

Both ask for `SCHED_RESET_ON_FORK`: a process or thread started afterwards begins at ordinary priority. The loop
sleeps between ticks, so a FIFO loop costs the machine only its ticks. When neither is permitted the caller says
so once and the loop runs at ordinary priority.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable
from dataclasses import dataclass

FIFO_PRIORITY = 10  # of 1-99: above ordinary threads, below the kernel's own (threaded IRQs run at 50)
NICE_VALUE = -10


@dataclass(frozen=True)
class Priority:
    """What the loop's threads got: `policy` "fifo", "nice" or "normal" (nothing was granted)."""

    policy: str
    value: int  # the FIFO priority, the nice value, or 0
    detail: str = ""

    def public(self) -> dict:
        return {"policy": self.policy, "value": self.value, "detail": self.detail}


def current() -> Priority:
    """The calling thread's scheduling policy and priority as they are now."""
    if not hasattr(os, "sched_getscheduler"):
        return Priority("normal", 0, "not Linux")
    policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    if policy in (os.SCHED_FIFO, os.SCHED_RR):
        return Priority("fifo" if policy == os.SCHED_FIFO else "rr", os.sched_getparam(0).sched_priority)
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    return Priority("nice" if nice < 0 else "normal", nice)


def _apply(tid: int, priority: Priority) -> None:
    reset = getattr(os, "SCHED_RESET_ON_FORK", 0)
    if priority.policy == "fifo":
        os.sched_setscheduler(tid, os.SCHED_FIFO | reset, os.sched_param(priority.value))
    elif priority.policy == "nice":
        os.setpriority(os.PRIO_PROCESS, tid, priority.value)  # on Linux: that thread alone


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [t.native_id for t in threading.enumerate() if t.native_id is not None]


def raise_priority(fifo_priority: int = FIFO_PRIORITY, nice: int = NICE_VALUE) -> Priority:
    """Raise the calling thread as far as permitted (the module's docstring); never raises."""
    if not hasattr(os, "sched_setscheduler"):
        return Priority("normal", 0, "scheduling priorities need Linux")
    try:
        _apply(0, Priority("fifo", fifo_priority))
        return Priority("fifo", fifo_priority)
    except (OSError, ValueError) as exc:
        fifo_error = str(exc)
    try:
        _apply(0, Priority("nice", nice))
        return Priority("nice", nice, f"SCHED_FIFO refused ({fifo_error})")
    except (OSError, ValueError) as exc:
        return Priority("normal", 0, f"SCHED_FIFO refused ({fifo_error}); nice {nice} refused ({exc}): needs "
                        "root, CAP_SYS_NICE or RLIMIT_RTPRIO / RLIMIT_NICE (ulimit -r / -e)")


def raise_process(exclude: Iterable[int | None] = (), fifo_priority: int = FIFO_PRIORITY,
                  nice: int = NICE_VALUE) -> Priority:
    """`raise_priority` for the calling thread, then the same for every other thread of this process (native
    thread ids) but `exclude`."""
    granted = raise_priority(fifo_priority, nice)
    if granted.policy == "normal":
        return granted
    skip = {threading.get_native_id(), *exclude}
    for tid in _threads():
        if tid not in skip:
            try:
                _apply(tid, granted)
            except (OSError, ValueError):  # a thread that ended meanwhile
                pass
    return granted
