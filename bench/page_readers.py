"""What the operator page and its neighbours read, from a process of its own: `python -m bench.page_readers PORT
[READS_PER_S]` keeps the page's status socket (`/ws/status`, a message every 2 s) open and makes READS_PER_S
(default 20) REST reads a second across the read routes, until stdin closes; then prints one JSON line:
{"reads": n, "status_messages": n, "errors": n}."""

from __future__ import annotations

import asyncio
import json
import sys
import threading

import httpx
import websockets

ROUTES = ("/api/health", "/api/models", "/api/recordings", "/api/robot/state", "/api/training")


async def main(port: int, per_s: float) -> dict:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    threading.Thread(target=lambda: (sys.stdin.read(), loop.call_soon_threadsafe(stop.set)), daemon=True).start()
    counts = {"reads": 0, "status_messages": 0, "errors": 0}

    async def status() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws/status") as ws:
            async for _ in ws:
                counts["status_messages"] += 1

    async def reads() -> None:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=10) as http:
            k = 0
            t0 = loop.time()
            while not stop.is_set():
                delay = t0 + k / per_s - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                try:
                    r = await http.get(ROUTES[k % len(ROUTES)])
                    counts["reads" if r.status_code == 200 else "errors"] += 1
                except httpx.HTTPError:
                    counts["errors"] += 1
                k += 1

    tasks = [asyncio.create_task(status()), asyncio.create_task(reads())]
    print("ready", flush=True)
    await stop.wait()
    for task in tasks:
        task.cancel()
    return counts


if __name__ == "__main__":
    print(json.dumps(asyncio.run(main(int(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2 else 20.0))),
          flush=True)
