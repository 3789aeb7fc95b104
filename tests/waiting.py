"""Waiting on a condition, the one way tests wait for something to happen (docs/testing.md).

`wait_until(predicate, timeout, interval)` polls `predicate` until it returns a truthy value and returns that
value; past `timeout` it raises `WaitTimeout` naming what it waited for and the last value seen.
`async_wait_until` is the same inside a coroutine (it yields to the event loop between polls; the predicate may
be a coroutine function). A sleep that paces something (frames at 200 Hz, a hold of known length) is not a wait
and stays a sleep.
"""

from __future__ import annotations

import asyncio
import inspect
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

T = TypeVar("T")

#: s; long enough for a loaded 2-core machine, short enough that a condition that never comes fails soon.
DEFAULT_TIMEOUT = 10.0
DEFAULT_INTERVAL = 0.01


class WaitTimeout(AssertionError):
    """The condition did not come within the timeout (an AssertionError, so pytest reports it as a failure)."""


def _what(predicate: Callable[..., Any], what: str | None) -> str:
    return what or getattr(predicate, "__qualname__", repr(predicate))


def wait_until(predicate: Callable[[], T], timeout: float = DEFAULT_TIMEOUT, interval: float = DEFAULT_INTERVAL,
               what: str | None = None) -> T:
    """Poll `predicate()` every `interval` s until it is truthy and return it; `WaitTimeout` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise WaitTimeout(f"waited {timeout:g} s for {_what(predicate, what)}; last value {value!r}")
        time.sleep(interval)


async def async_wait_until(predicate: Callable[[], T | Awaitable[T]], timeout: float = DEFAULT_TIMEOUT,
                           interval: float = DEFAULT_INTERVAL, what: str | None = None) -> T:
    """`wait_until` inside a coroutine: the event loop runs between polls; `predicate` may return an awaitable."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if inspect.isawaitable(value):
            value = await value
        if value:
            return value  # type: ignore[return-value]
        if time.monotonic() >= deadline:
            raise WaitTimeout(f"waited {timeout:g} s for {_what(predicate, what)}; last value {value!r}")
        await asyncio.sleep(interval)
