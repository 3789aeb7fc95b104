"""How many CPUs this process may run on: the count the worker pools size themselves by."""

from __future__ import annotations

import os


def usable_cpus() -> int:
    """How many CPUs the calling thread may run on (its affinity where the OS has one, else the machine's)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1
