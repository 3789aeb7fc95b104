"""A short scheduler slice for the control path's threads: their wake-ups run sooner, with no privilege needed.

Linux's fair scheduler (EEVDF, 6.6+) gives each thread a slice, the time it may run before another runnable
thread of the same priority takes its CPU (1.4 ms on a 2-CPU machine by default, more on larger ones). A thread
that asks for a shorter one (`sched_setattr`'s `sched_runtime`, Linux 6.12+, 0.1-100 ms) gets an earlier
deadline, so when it wakes on a busy CPU it preempts the thread running there instead of waiting out that
thread's slice. That is what the control path does 200-1000 times a second, while browsers connecting to the
scene, the scene's own process or a retrain keep both CPUs of a small machine busy (the time the event loop's
thread waits on the run queue, with and without: bench/results/console_latency.notes.md).

The slice also bounds how long the thread runs before another runnable thread may take its CPU, so one shorter
than the control path's work for a frame would cut frames in the middle; the default (`control_slice_us`)
leaves a frame inside one slice.

The thread's share of the CPU is unchanged (that is its nice value's), only when it gets it: unlike a real-time
policy or a negative nice value this needs no capability, so the service asks for it by default
(`control_slice_us`, 0: the kernel's default). The request keeps the thread's policy and nice value and sets
`SCHED_RESET_ON_FORK`, so the threads and processes it starts (training, the scene, the route handlers'
workers) begin with the kernel's default slice. On a kernel before 6.12 the call succeeds and changes nothing:
`request` reads the slice back and says so. A `SCHED_FIFO`/`SCHED_RR` thread (`--realtime`) has no slice and is
left as it is.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform
from dataclasses import dataclass

#: The kernel clamps a requested slice to this range (ns).
MIN_SLICE_NS, MAX_SLICE_NS = 100_000, 100_000_000
_RESET_ON_FORK = 0x01  # SCHED_FLAG_RESET_ON_FORK
_FAIR_POLICIES = (0, 3, 5)  # SCHED_OTHER, SCHED_BATCH, SCHED_IDLE
#: (sched_setattr, sched_getattr) by machine: x86-64's own numbers, the generic table for arm64 and RISC-V.
_SYSCALLS = {"x86_64": (314, 315), "aarch64": (274, 275), "arm64": (274, 275), "riscv64": (274, 275)}


class _Attr(ctypes.Structure):
    """`struct sched_attr` as of its first version (48 bytes), all a fair thread's slice needs."""

    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32), ("sched_flags", ctypes.c_uint64),
                ("sched_nice", ctypes.c_int32), ("sched_priority", ctypes.c_uint32),
                ("sched_runtime", ctypes.c_uint64), ("sched_deadline", ctypes.c_uint64),
                ("sched_period", ctypes.c_uint64)]


@dataclass(frozen=True)
class Slice:
    """What a thread got: `ns` its slice as the kernel reports it (None: not known), `custom` whether it is the
    one asked for, `detail` why not."""

    ns: int | None
    custom: bool
    detail: str = ""

    def public(self) -> dict:
        return {"slice_us": None if self.ns is None else round(self.ns / 1000, 1), "custom": self.custom,
                "detail": self.detail}


def _syscalls() -> tuple[int, int] | None:
    if not hasattr(os, "sched_setscheduler"):  # not Linux
        return None
    return _SYSCALLS.get(platform.machine())


@functools.cache
def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def _call(number: int, *args: int | ctypes._Pointer) -> int:
    if _libc().syscall(number, *args) != 0:
        return ctypes.get_errno()
    return 0


def _get(tid: int) -> _Attr | str:
    numbers = _syscalls()
    if numbers is None:
        return f"sched_setattr is not known on {platform.system()} {platform.machine()}"
    attr = _Attr()
    errno = _call(numbers[1], tid, ctypes.byref(attr), ctypes.sizeof(_Attr), 0)
    return os.strerror(errno) if errno else attr


def current(tid: int = 0) -> Slice:
    """Thread `tid`'s slice (0: the calling thread)."""
    attr = _get(tid)
    if isinstance(attr, str):
        return Slice(None, False, attr)
    if attr.sched_policy not in _FAIR_POLICIES:
        return Slice(None, False, "a real-time thread has no slice")
    return Slice(attr.sched_runtime or None, False)


def request(slice_ns: int, tid: int = 0) -> Slice:
    """Ask for a slice of `slice_ns` (0: the kernel's default) for thread `tid` (0: the calling thread), keeping
    its policy and nice value; never raises. Its `custom` says whether the kernel now reports that slice."""
    attr = _get(tid)
    if isinstance(attr, str):
        return Slice(None, False, attr)
    if attr.sched_policy not in _FAIR_POLICIES:
        return Slice(None, False, "a real-time thread has no slice")
    wanted = 0 if slice_ns <= 0 else min(max(slice_ns, MIN_SLICE_NS), MAX_SLICE_NS)
    new = _Attr(size=ctypes.sizeof(_Attr), sched_policy=attr.sched_policy, sched_flags=_RESET_ON_FORK,
                sched_nice=attr.sched_nice, sched_runtime=wanted)
    errno = _call(_syscalls()[0], tid, ctypes.byref(new), 0)  # type: ignore[index]  # _get checked it
    if errno:
        return Slice(attr.sched_runtime or None, False, f"sched_setattr refused: {os.strerror(errno)}")
    got = current(tid)
    if wanted == 0:
        return got
    if got.ns != wanted:
        return Slice(got.ns, False, "this kernel keeps its own slice (custom slices need Linux 6.12+)")
    return Slice(got.ns, True)
