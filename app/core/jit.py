"""Compiled kernels for the hot path, with numba.

A tick's cost is set less by arithmetic than by how much code and data it touches: after the process sleeps
between ticks every numpy or Python call runs from cold caches. A compiled kernel touches a few kilobytes of
machine code where the same work through small-array numpy touches the interpreter, numpy's dispatch and dozens
of ufunc loops.

`kernel(signature)` compiles eagerly at import (explicit signature: no compile on a live frame), caches the
machine code on disk (`NUMBA_CACHE_DIR` moves it; the first import on a new install compiles), and releases the
GIL while it runs (`nogil`). numba's own cache index is stamped with the source of the kernel's file only, yet
a kernel's machine code holds every jitted function it calls, compiled in: a kernel calling one from another
module (the safety kernel calls `planning.braking_speed_scalar`) would load the old machine code after that
module changed. So a kernel's index here is stamped with the sources of its module and of every module of its
own package that it imports, transitively (`source_files`): a change to any of them recompiles it. Kernels are
plain Python over arrays and floats, so `NUMBA_DISABLE_JIT=1` runs the very same source interpreted, and tests
compare both (`.py_func`). Floating point follows IEEE without fast-math or contraction, as the interpreted
source does.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numba
from numba.core import typeinfer
from numba.core.caching import FunctionCache
from numba.core.dispatcher import Dispatcher

F = TypeVar("F", bound=Callable[..., Any])


def _module_file(name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


@functools.cache
def _imports(path: Path, package: str) -> frozenset[Path]:
    """The files of the modules of `package` that the module at `path` imports (anywhere in it)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_bytes(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]  # a name may be a module
        else:
            continue
        for name in names:
            if name.split(".")[0] == package and (file := _module_file(name)) is not None:
                out.add(file)
    return frozenset(out)


def source_files(py_func: Callable[..., Any]) -> list[Path]:
    """`py_func`'s module file and those of every module of the same top-level package it imports, transitively:
    what the machine code compiled from `py_func` can depend on."""
    module = py_func.__module__
    path = _module_file(module)
    if path is None:
        return []
    package = module.split(".")[0]
    seen: set[Path] = set()
    todo = [path]
    while todo:
        file = todo.pop()
        if file not in seen:
            seen.add(file)
            todo.extend(_imports(file, package))
    return sorted(seen)


def source_stamp(py_func: Callable[..., Any]) -> str:
    """A hash of the contents of `source_files(py_func)`."""
    return _hash_files(tuple(source_files(py_func)))


@functools.cache
def _hash_files(files: tuple[Path, ...]) -> str:  # the kernels of one module share their files: hashed once
    digest = hashlib.sha256()
    for file in files:
        digest.update(str(file).encode() + b"\0" + file.read_bytes() + b"\0")
    return digest.hexdigest()


class SourceTreeCache(FunctionCache):
    """numba's on-disk cache of one function, its index stamped with `source_stamp` besides numba's own stamp
    (its file's hash): an index written for other sources of the function's imports is stale, and recompiled."""

    def __init__(self, py_func: Callable[..., Any]) -> None:
        super().__init__(py_func)
        cache_file = self._cache_file
        cache_file._source_stamp = (cache_file._source_stamp, source_stamp(py_func))


def kernel(signature: str) -> Callable[[F], F]:
    """Decorator: compile `fn` for `signature` now, cached on disk (`SourceTreeCache`), GIL released while it
    runs. What `numba.njit(signature, cache=True, nogil=True)` does, with the cache stamped by every source the
    machine code depends on."""
    def wrap(fn: F) -> F:
        disp = numba.njit(nogil=True)(fn)  # lazy: nothing compiled yet
        if not isinstance(disp, Dispatcher):  # NUMBA_DISABLE_JIT=1: the plain function
            return disp  # type: ignore[no-any-return]
        disp._cache = SourceTreeCache(fn)
        with typeinfer.register_dispatcher(disp):  # as numba's decorator: a kernel may call itself
            disp.compile(signature)
        disp.disable_compile()
        return disp  # type: ignore[return-value]
    return wrap


def interpreted(fn: Any) -> Callable[..., Any]:
    """The plain-Python source of a kernel (itself when JIT is disabled), for tests."""
    return getattr(fn, "py_func", fn)
