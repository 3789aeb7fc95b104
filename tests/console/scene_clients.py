"""Scene clients in a process of their own (so their work never shares the measuring client's interpreter):
`python -m tests.console.scene_clients URL N DELAY_S ROUNDS PERIOD_S` waits DELAY_S, then every PERIOD_S (ROUNDS
times) opens N scene WebSockets at once (as N browsers would, Viser's subprotocol, no rendering), reads each
until the scene has arrived (200 kB or 10 s) and closes them; it prints one JSON line, a list of
{"start": perf_counter, "end": perf_counter, "bytes": [...]}, one per round."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time

import websockets

SCENE_BYTES = 200_000


async def _one(url: str) -> int:
    import viser

    got = 0
    async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                                  compression=None) as ws:
        deadline = time.monotonic() + 10
        while got < SCENE_BYTES and time.monotonic() < deadline:
            with contextlib.suppress(TimeoutError):
                got += len(await asyncio.wait_for(ws.recv(), 1.0))
    return got


async def _main(url: str, n: int, delay: float, rounds: int, period: float) -> list[dict]:
    t0 = time.perf_counter() + delay
    out = []
    for k in range(rounds):
        await asyncio.sleep(max(0.0, t0 + k * period - time.perf_counter()))
        start = time.perf_counter()
        sizes = await asyncio.gather(*(_one(url) for _ in range(n)))
        out.append({"start": start, "end": time.perf_counter(), "bytes": list(sizes)})
    return out


if __name__ == "__main__":
    url, n, delay, rounds, period = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), \
        float(sys.argv[5])
    print(json.dumps(asyncio.run(_main(url, n, delay, rounds, period))), flush=True)
