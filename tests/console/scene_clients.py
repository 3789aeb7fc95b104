"""Scene clients in a process of their own (so their work never shares the measuring client's interpreter):
`python -m tests.console.scene_clients URL N DELAY_S ROUNDS PERIOD_S` waits DELAY_S, then every PERIOD_S (ROUNDS
times) opens N scene WebSockets at once (as N browsers would, Viser's subprotocol, no rendering), reads each
until the whole scene has arrived (Viser's `ReplayDoneMessage` closes a new client's backlog; at most 10 s) and
closes them; it prints one JSON line, a list of {"start": perf_counter, "end": perf_counter, "bytes": [...],
"complete": [...]}, one per round."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time

from websockets.asyncio.client import connect

from bench.scene_readers import SUBPROTOCOL, replay_done


async def _one(url: str) -> tuple[int, bool]:
    got, done = 0, False
    async with connect(url, subprotocols=[SUBPROTOCOL], max_size=None, compression=None) as ws:
        deadline = time.monotonic() + 10
        while not done and time.monotonic() < deadline:
            with contextlib.suppress(TimeoutError):
                message = await asyncio.wait_for(ws.recv(), 1.0)
                got += len(message)
                done = isinstance(message, bytes) and replay_done(message)
    return got, done


async def _main(url: str, n: int, delay: float, rounds: int, period: float) -> list[dict]:
    t0 = time.perf_counter() + delay
    out = []
    for k in range(rounds):
        await asyncio.sleep(max(0.0, t0 + k * period - time.perf_counter()))
        start = time.perf_counter()
        got = await asyncio.gather(*(_one(url) for _ in range(n)))
        out.append({"start": start, "end": time.perf_counter(), "bytes": [b for b, _ in got],
                    "complete": [c for _, c in got]})
    return out


if __name__ == "__main__":
    url, n, delay, rounds, period = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), \
        float(sys.argv[5])
    print(json.dumps(asyncio.run(_main(url, n, delay, rounds, period))), flush=True)
