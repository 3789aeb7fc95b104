"""A raised scheduling priority for the control path's thread (`--realtime`, `EMBODY_REALTIME`).

The control path (operator socket -> model -> safety -> driver -> subscribers) runs on the event loop's thread.
`raise_priority()`, called on that thread, asks Linux for the first of these that it grants:

1. `SCHED_FIFO` at `FIFO_PRIORITY` (needs root, `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` >= that priority, e.g.
   `ulimit -r 10` / `@realtime - rtprio 10` in limits.conf): the thread runs before every ordinary thread the
   moment it is runnable, so a browser's GPU process or a retrain can no longer delay a frame.
2. nice `NICE_VALUE` (needs `CAP_SYS_NICE` or an `RLIMIT_NICE`, `ulimit -e 30`): a larger share of the CPU, but
   still time-shared with everything else.

Both ask for `SCHED_RESET_ON_FORK`: every process and thread this thread starts afterwards (training, the
scene's process, the route handlers' worker threads, the recorder's writer) begins at ordinary priority, so only
the control path runs raised.
When neither is permitted, one warning names what is missing and the service goes on at ordinary priority.

The cost: a SCHED_FIFO thread that never sleeps starves every ordinary thread of its CPU (the kernel's RT
throttling still leaves them 5 %: `/proc/sys/kernel/sched_rt_runtime_us`). With `--busy-poll` the loop spins
while frames stream, so combine the two only with `--cpu N` on a machine with a CPU to spare.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

log = logging.getLogger("embody.realtime")

FIFO_PRIORITY = 10  # of 1-99: above ordinary threads, below the kernel's own (threaded IRQs run at 50)
NICE_VALUE = -10


@dataclass(frozen=True)
class Priority:
    """What the control path's thread got: `policy` "fifo", "nice" or "normal" (nothing was granted)."""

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


def raise_priority(fifo_priority: int = FIFO_PRIORITY, nice: int = NICE_VALUE) -> Priority:
    """Raise the calling thread's priority as far as permitted (see the module's docstring); never raises."""
    if not hasattr(os, "sched_setscheduler"):
        log.warning("--realtime: scheduling priorities need Linux; running at ordinary priority")
        return Priority("normal", 0, "not Linux")
    reset = getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | reset, os.sched_param(fifo_priority))
        return Priority("fifo", fifo_priority)
    except (OSError, ValueError) as exc:
        fifo_error = str(exc)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        try:  # let children start again at nice 0 (an unprivileged thread may set this flag)
            os.sched_setscheduler(0, os.SCHED_OTHER | reset, os.sched_param(0))
        except (OSError, ValueError):
            pass
        return Priority("nice", nice, f"SCHED_FIFO refused ({fifo_error})")
    except (OSError, ValueError) as exc:
        log.warning("--realtime refused: SCHED_FIFO (%s) and nice %d (%s) need root, CAP_SYS_NICE or "
                    "RLIMIT_RTPRIO / RLIMIT_NICE (ulimit -r / -e); the control path runs at ordinary priority",
                    fifo_error, nice, exc)
        return Priority("normal", 0, f"refused: {fifo_error}; {exc}")
