"""The service's taps: the hooks its recorders and demonstration takes read every frame, target and event through.

The hot path reads `Taps.active`, a tuple: adding or removing a tap builds a new tuple and swaps the reference,
so a frame never sees a half-changed list (the lock only orders writers: recordings started from Viser threads,
demonstration takes on the event loop). A tap must not block; one that raises is logged and skipped.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

log = logging.getLogger("embody.service")

Tap = Callable[[str, dict[str, Any]], None]  # (topic, message) -> None; must not block


class Taps:
    def __init__(self) -> None:
        self.active: tuple[Tap, ...] = ()
        self._lock = threading.Lock()

    def add(self, tap: Tap) -> None:
        with self._lock:
            self.active = (*self.active, tap)

    def remove(self, tap: Tap) -> None:
        with self._lock:
            self.active = tuple(t for t in self.active if t != tap)

    def publish(self, topic: str, msg: dict[str, Any]) -> None:
        """Hand `msg` to every tap; one that fails never breaks the control path."""
        for tap in self.active:
            try:
                tap(topic, msg)
            except Exception:
                log.exception("tap failed on %s", topic)
