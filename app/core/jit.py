"""Compiled kernels for the hot path, with numba.

On this class of machine a frame's cost is set less by arithmetic than by how much code and data it touches:
after the process idles a few milliseconds between frames (200 Hz) every numpy or Python call runs from cold
caches and costs several times its warm figure. A compiled kernel touches a few kilobytes of machine code where
the same work through small-array numpy touches the interpreter, numpy's dispatch and dozens of ufunc loops.

`kernel(signature)` compiles eagerly at import (explicit signature: no compile on a live frame), caches the
machine code on disk (`NUMBA_CACHE_DIR` moves it; the first import on a new install compiles in a second or
two), and releases the GIL while it runs (`nogil`). Kernels are plain Python over arrays and floats, so
`NUMBA_DISABLE_JIT=1` runs the very same source interpreted, and tests compare both (`.py_func`).
Floating point follows IEEE without fast-math or contraction, as the interpreted source does.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(signature: str) -> Callable[[F], F]:
    """Decorator: compile `fn` for `signature` now, cached on disk, GIL released while it runs."""
    def wrap(fn: F) -> F:
        return numba.njit(signature, cache=True, nogil=True)(fn)  # type: ignore[return-value]
    return wrap


def interpreted(fn: Any) -> Callable[..., Any]:
    """The plain-Python source of a kernel (itself when JIT is disabled), for tests."""
    return getattr(fn, "py_func", fn)
