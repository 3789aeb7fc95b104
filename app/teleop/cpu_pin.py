"""`embody serve --cpu N`: run the service's event loop (and the threads it starts) on one CPU.

Why: a busy-polling loop (app/teleop/busy_poll.py) that the scheduler moves between CPUs loses the warm caches it
spins for, and shares each CPU in turn with the client and the trainer. Pinned, it stays put and everything else
runs on the other CPUs. `python -m bench --only latency` measures it (the `--busy-poll --cpu` rows). Linux only.

What: `pin_loop_thread(cpu)` pins the calling thread, the event loop's; threads and processes it starts later
inherit the pin (the simulator's control thread, worker threads). A process that only watches the control path
must not share the loop's CPU: a training process is handed the other CPUs (`pin_loop_thread`'s result) and moves
there first (`move_to`); the scene's process is started on them (`starting_on`), since a child inherits the
affinity of the thread that starts it and its threads start before it could move itself.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager


def pin_loop_thread(cpu: int) -> set[int]:
    """Pin the calling thread to `cpu` (the settings checked it is ours); returns the CPUs left for everything
    else: the ones this thread could use, less `cpu` (`{cpu}` on a 1-CPU machine)."""
    allowed = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    return (allowed - {cpu}) or {cpu}


def move_to(cpus: set[int] | None) -> None:
    """In a child process of a pinned service: run on `cpus` (None: leave the affinity as inherited)."""
    if cpus and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cpus)


@contextmanager
def starting_on(cpus: set[int] | None) -> Iterator[None]:
    """Run the block (a child process's start) with the calling thread on `cpus`, then give the thread back the
    affinity it had: the child is born on `cpus`. None (no pin), or an OS without affinity: nothing changes."""
    if not cpus or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)
