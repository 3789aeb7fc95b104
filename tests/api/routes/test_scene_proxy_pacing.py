"""The scene proxy hands the service's loop back between large scene messages: a new browser's scene (about
1 MB in two large messages, three browsers at once in tests/console/test_scene_process.py) never holds an
operator frame behind the whole batch."""

from __future__ import annotations

import asyncio

from app.api.routes.scene_proxy import SEND_QUANTUM, _Channel, _forward, _RelayLoop


class _Browser:
    """Records the proxy's sends; during the first one an operator frame arrives (a callback on the loop)."""

    def __init__(self, events: list) -> None:
        self.events = events

    async def send_bytes(self, data: bytes) -> None:
        self.events.append(("send", len(data)))
        if len(self.events) == 1:
            asyncio.get_running_loop().call_soon(self.events.append, ("frame", 0))

    async def send_text(self, text: str) -> None:
        self.events.append(("send", len(text)))


def _forwarded(sizes: list[int]) -> list[tuple[str, int]]:
    async def scenario() -> list[tuple[str, int]]:
        relay = _RelayLoop()
        events: list[tuple[str, int]] = []
        try:
            channel = _Channel(asyncio.get_running_loop(), relay)
            for n in sizes:  # one batch: the relay read them all before the service's loop woke
                channel.push((2, b"x" * n))
            channel.push(None)
            await asyncio.wait_for(_forward(channel, _Browser(events)), 5)
        finally:
            relay.stop()
        return events

    return asyncio.run(scenario())


def test_a_frame_arriving_during_a_large_message_runs_before_the_next_one():
    events = _forwarded([806_000, 208_000, 3_000])  # a new browser's scene, as Viser sends it
    assert events == [("send", 806_000), ("frame", 0), ("send", 208_000), ("send", 3_000)]


def test_small_messages_go_out_in_one_pass_up_to_the_quantum():
    n = SEND_QUANTUM // 4
    events = _forwarded([n] * 3)
    assert events == [("send", n)] * 3 + [("frame", 0)]  # 3/4 of the quantum: no pass in between
