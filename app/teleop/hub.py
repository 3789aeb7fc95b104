"""Fan-out of robot messages to any number of `/ws/robot` subscribers.

Each subscriber owns a bounded deque: the hot path appends and never waits; when a subscriber falls behind,
its own oldest messages are dropped (and counted), so a slow client never slows the robot or the others.
"""

from __future__ import annotations

import asyncio
from collections import deque
from dataclasses import dataclass, field
from itertools import count


@dataclass(eq=False)
class Subscriber:
    maxlen: int
    id: int = field(default_factory=count(1).__next__)
    queue: deque[str] = field(init=False)
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    dropped: int = 0
    sent: int = 0

    def __post_init__(self) -> None:
        self.queue = deque(maxlen=self.maxlen)

    def offer(self, text: str) -> None:
        if len(self.queue) == self.maxlen:
            self.dropped += 1  # deque(maxlen) drops the oldest on append
        self.queue.append(text)
        self.ready.set()

    async def next_batch(self) -> list[str]:
        while not self.queue:
            self.ready.clear()
            await self.ready.wait()
        batch = list(self.queue)
        self.queue.clear()
        return batch


class Hub:
    def __init__(self, queue_size: int = 256) -> None:
        self.queue_size = queue_size
        self.subscribers: set[Subscriber] = set()

    def subscribe(self) -> Subscriber:
        sub = Subscriber(self.queue_size)
        self.subscribers.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self.subscribers.discard(sub)

    def publish(self, text: str) -> None:
        for sub in self.subscribers:
            sub.offer(text)
