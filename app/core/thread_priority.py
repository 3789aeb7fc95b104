"""The threads that run at the control path's scheduling priority when `--realtime` raised it.

The control path runs on the event loop's thread, raised to `SCHED_FIFO` (or a negative nice) by
`app.core.realtime`. It waits on other threads of its process: on the simulated driver's thread for the arm's
lock, and on any thread for the interpreter's lock (the GIL). When one of those runs at ordinary priority and
a browser's threads preempt it while it holds a lock, the raised control path waits for as long as the browser
keeps it off the CPU: a priority inversion (measured on a 2-core VM with a headless Chromium rendering the
scene: frames waited up to 16-44 ms between the client's send and the service reading them; with the
service's threads following the loop's priority, under 6 ms; bench/results/console_latency.notes.md).

So a thread of the service's process that takes the GIL while frames stream runs inside `following()` (or
has `followed(target)` as its target): while a
priority is granted (`grant`, called once the control path's thread got it) the thread runs at the same one.
A thread that enters before the grant is raised by it; `revoke` (the service stopping) returns every follower to
ordinary priority. Threads and processes the followers start begin at ordinary priority
(`SCHED_RESET_ON_FORK`), as the control path's own children do.

The same threads follow the control path's scheduler slice (`app.core.sched_slice`, asked for by default):
`grant_slice(ns)` gives every follower, now and until `grant_slice(0)`, that slice, so a follower holding the
interpreter's lock is not kept off a busy CPU any longer than the control path would be.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Callable, Iterator
from typing import Any

from app.core import sched_slice

log = logging.getLogger("embody.realtime")

_lock = threading.Lock()
_granted: tuple[str, int] | None = None  # ("fifo", priority) or ("nice", value)
_followers: dict[int, str] = {}  # native thread id -> thread name
_slice_ns = 0  # the followers' scheduler slice; 0: the kernel's default


def _apply(tid: int, granted: tuple[str, int] | None) -> None:
    """Set thread `tid` to `granted`, or back to ordinary priority for None; a refusal is logged, not raised."""
    reset = getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        if granted is not None and granted[0] == "fifo":
            os.sched_setscheduler(tid, os.SCHED_FIFO | reset, os.sched_param(granted[1]))
            return
        os.sched_setscheduler(tid, os.SCHED_OTHER | reset, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, tid, granted[1] if granted is not None else 0)  # Linux: per thread
    except (OSError, ValueError) as exc:
        log.debug("thread %d keeps its priority: %s", tid, exc)


def grant(policy: str, value: int) -> None:
    """The control path runs at `policy` ("fifo": that SCHED_FIFO priority; "nice": that nice value): every
    follower, now and until `revoke`, runs at it too. Other policies grant nothing."""
    if not hasattr(os, "sched_setscheduler") or policy not in ("fifo", "nice"):
        return
    global _granted
    with _lock:
        _granted = (policy, value)
        for tid in _followers:
            _apply(tid, _granted)


def revoke() -> None:
    """Nothing granted any more: the followers return to ordinary priority."""
    global _granted
    with _lock:
        if _granted is None:
            return
        _granted = None
        for tid in _followers:
            _apply(tid, None)


def grant_slice(slice_ns: int) -> None:
    """Every follower, now and until `grant_slice(0)`, asks for a scheduler slice of `slice_ns` (0: back to the
    kernel's default; `app.core.sched_slice`)."""
    global _slice_ns
    with _lock:
        if slice_ns == _slice_ns:
            return
        _slice_ns = slice_ns
        for tid in _followers:
            sched_slice.request(slice_ns, tid)


def followers() -> list[str]:
    """The names of the threads following the control path's priority now."""
    with _lock:
        return sorted(_followers.values())


@contextlib.contextmanager
def following() -> Iterator[None]:
    """Run the calling thread at the control path's priority while inside (module docstring); on leaving, the
    thread is ordinary again."""
    if not hasattr(os, "sched_setscheduler"):
        yield
        return
    tid = threading.get_native_id()
    with _lock:
        nested = tid in _followers
        _followers[tid] = threading.current_thread().name
        if _granted is not None:
            _apply(tid, _granted)
        if _slice_ns:
            sched_slice.request(_slice_ns, tid)
    if nested:  # the outer `following()` keeps and ends it
        yield
        return
    try:
        yield
    finally:
        with _lock:
            del _followers[tid]
            if _granted is not None:
                _apply(tid, None)
            if _slice_ns:
                sched_slice.request(0, tid)


def followed(target: Callable[..., Any]) -> Callable[..., None]:
    """`target` as a thread's target that runs inside `following()`."""
    def run(*args: Any, **kwargs: Any) -> None:
        with following():
            target(*args, **kwargs)
    run.__name__ = getattr(target, "__name__", "run")
    return run
